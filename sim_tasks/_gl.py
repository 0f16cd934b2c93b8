"""Choose MuJoCo's offscreen GL backend, then import mujoco.

MuJoCo binds its GL backend when it is first imported, from the ``MUJOCO_GL`` environment
variable, so this module must run before anything else imports mujoco. ``sim_tasks/__init__``
imports it first. Policy:

* ``MUJOCO_GL`` set by the user: honoured as is.
* unset: ``egl`` (headless, works with Mesa's llvmpipe); if importing mujoco with EGL fails, retry
  once with ``osmesa``.
* neither works: :class:`~sim_tasks.errors.SimError` naming ``MUJOCO_GL``.

Errors that only appear when a GL context is created (at the first render) are turned into the
same one-line error by :func:`gl_error`.
"""

from __future__ import annotations

import os
import sys
import types

from .errors import SimError

_FALLBACK = "osmesa"


def _purge() -> None:
    """Forget a half-imported mujoco / PyOpenGL so the next import starts clean."""
    for name in list(sys.modules):
        if name == "mujoco" or name.startswith(("mujoco.", "OpenGL")):
            del sys.modules[name]


def _import_mujoco() -> types.ModuleType:
    user_choice = os.environ.get("MUJOCO_GL")
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco

        return mujoco
    except Exception as exc:  # ImportError, AttributeError from PyOpenGL, OSError from ctypes
        first = exc
    if user_choice is None:
        _purge()
        os.environ["MUJOCO_GL"] = _FALLBACK
        # mujoco.egl pinned PyOpenGL to EGL; osmesa needs its own platform.
        if os.environ.get("PYOPENGL_PLATFORM", "").lower() == "egl":
            os.environ["PYOPENGL_PLATFORM"] = _FALLBACK
        try:
            import mujoco

            return mujoco
        except Exception as exc:
            raise SimError(
                f"MUJOCO_GL: importing mujoco failed with egl ({first}) and with osmesa ({exc}); "
                "install Mesa EGL or libosmesa6, or set MUJOCO_GL=disable to run without rendering"
            ) from None
    raise SimError(
        f"MUJOCO_GL={user_choice!r}: importing mujoco failed ({first}); try MUJOCO_GL=egl or "
        "MUJOCO_GL=osmesa"
    ) from None


mujoco = _import_mujoco()


def gl_error(exc: BaseException) -> SimError:
    """One-line error for a GL context that could not be created or used."""
    backend = os.environ.get("MUJOCO_GL", "")
    return SimError(
        f"MUJOCO_GL={backend!r}: offscreen rendering is unavailable ({type(exc).__name__}: {exc}); "
        "set MUJOCO_GL=egl or MUJOCO_GL=osmesa before importing mujoco"
    )
