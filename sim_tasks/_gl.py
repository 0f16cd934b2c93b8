"""Choose MuJoCo's offscreen GL backend, then import mujoco.

MuJoCo binds its GL backend from the ``MUJOCO_GL`` environment variable when it is first
imported, so this module must run before anything else imports mujoco; ``sim_tasks/__init__``
imports it first. Policy:

* ``MUJOCO_GL`` set by the user: honoured as is (an invalid value fails at import, naming it).
* unset: ``egl`` (headless; works with Mesa's llvmpipe). If the EGL backend cannot be loaded or
  its context cannot be created, fall back once to ``osmesa``.
* neither works: the first *render* raises :class:`~sim_tasks.errors.SimError` naming
  ``MUJOCO_GL``. Physics-only rollouts never need GL and keep working.
"""

from __future__ import annotations

import os
import sys
import types
from typing import Any

from .errors import SimError

_USER_CHOICE = os.environ.get("MUJOCO_GL")
os.environ.setdefault("MUJOCO_GL", "egl")


def _import_mujoco() -> types.ModuleType:
    try:
        import mujoco
    except Exception as exc:  # e.g. RuntimeError for an invalid MUJOCO_GL value
        raise SimError(
            f"MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: importing mujoco failed ({exc}); "
            "use MUJOCO_GL=egl or MUJOCO_GL=osmesa"
        ) from None
    return mujoco


mujoco = _import_mujoco()

_failures: list[str] = []


def _is_missing(cls: Any) -> bool:
    """mujoco >= 4 swallows backend import errors and leaves a placeholder class."""
    return cls is None or getattr(cls, "__name__", "") == "_MissingGLContext"


def _osmesa_context_class() -> Any:
    """Load MuJoCo's OSMesa backend in place of EGL (PyOpenGL must be re-imported for it)."""
    for name in list(sys.modules):
        if name.startswith(("OpenGL", "mujoco.egl", "mujoco.osmesa")):
            del sys.modules[name]
    os.environ["MUJOCO_GL"] = "osmesa"
    os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    from mujoco.osmesa import GLContext

    return GLContext


def gl_error(exc: BaseException | str) -> SimError:
    """One-line error for offscreen rendering that is unavailable."""
    what = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    return SimError(
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: offscreen rendering is unavailable "
        f"({what}); set MUJOCO_GL=egl (Mesa EGL) or MUJOCO_GL=osmesa (libosmesa6) before "
        "importing mujoco"
    )


def create_context(width: int, height: int) -> Any:
    """A current GL context, with the egl -> osmesa fallback when the user chose no backend."""
    cls: Any = getattr(mujoco, "GLContext", None)
    attempts: list[str] = []
    if not _is_missing(cls):
        try:
            ctx = cls(width, height)
            ctx.make_current()
            return ctx
        except Exception as exc:
            attempts.append(f"{os.environ.get('MUJOCO_GL')}: {type(exc).__name__}: {exc}")
    else:
        attempts.append(f"{os.environ.get('MUJOCO_GL')}: backend could not be loaded")
    if _USER_CHOICE is None and os.environ.get("MUJOCO_GL") == "egl":
        try:
            ctx = _osmesa_context_class()(width, height)
            ctx.make_current()
            return ctx
        except Exception as exc:
            attempts.append(f"osmesa: {type(exc).__name__}: {exc}")
    raise gl_error("; ".join(a.splitlines()[0] for a in attempts))
