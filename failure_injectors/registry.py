"""Registry of failure modes and benign variations, and which apply to which task."""

from __future__ import annotations

from typing import Any

from watchdog.core.errors import UnknownNameError

from .background import Background
from .base import BaseInjector
from .camera_pose import CameraPoseInjector
from .camera_shift import CameraShift
from .distractor import DistractorInjector
from .drop import Drop
from .light_direction import LightDirection
from .lighting import Lighting
from .misplacement import Misplacement
from .missed_object import MissedObject
from .object_color import ObjectColor
from .object_size import ObjectSize
from .order_violation import OrderViolation
from .swap import Swap
from .table_texture import TableTexture
from .wrong_bin import WrongBin

FAILURES: dict[str, type[BaseInjector]] = {
    c.name: c for c in (Misplacement, Swap, Drop, MissedObject, WrongBin, OrderViolation)
}
# Order matters: the default three first (their seeds and datasets are as before); then the
# domain-randomisation variations of issue 18 item 5 (Colosseum's factors), which are opt-in.
BENIGN: dict[str, type[BaseInjector]] = {
    c.name: c
    for c in (
        DistractorInjector,
        CameraShift,
        Lighting,
        ObjectColor,
        ObjectSize,
        TableTexture,
        LightDirection,
        CameraPoseInjector,
        Background,
    )
}
# Benign variations a dataset gets when none are named (``generate_dataset(benign=None)``, a
# suite's ``"benign": null``, ``watchdog generate`` without ``--benign``). The others must be
# named: adding them to the default would add test episodes (and shift the test split's
# indices) in every existing default dataset, the demo's included.
DEFAULT_BENIGN = ("distractor", "camera_shift", "lighting")
TASKS = ("table_setting", "conveyor_sorting")


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise UnknownNameError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")


def failure_modes(task: str) -> tuple[str, ...]:
    """The failure modes valid for ``task``, in registry order."""
    _check_task(task)
    return tuple(n for n, c in FAILURES.items() if task in c.tasks)


def benign_modes(task: str, *, opt_in: bool = False) -> tuple[str, ...]:
    """The default benign variations valid for ``task`` (:data:`DEFAULT_BENIGN`), in registry
    order; with ``opt_in``, every benign variation valid for it (the opt-in ones after)."""
    _check_task(task)
    return tuple(
        n for n, c in BENIGN.items() if task in c.tasks and (opt_in or n in DEFAULT_BENIGN)
    )


def make_injector(name: str, task: str, **options: Any) -> BaseInjector:
    """Build injector ``name`` (a failure mode or a benign variation) for ``task``.

    Raises:
        UnknownNameError: unknown task, or ``name`` is not a mode valid for ``task`` (the
            message lists the valid ones).
        ConfigError: an unknown or invalid option.
    """
    _check_task(task)
    cls = FAILURES.get(name) or BENIGN.get(name)
    if cls is None or task not in cls.tasks:
        valid = [*failure_modes(task), *benign_modes(task, opt_in=True)]
        what = "unknown" if cls is None else "not applicable"
        raise UnknownNameError(
            f"{what} failure mode or benign variation {name!r} for task {task!r}; valid: "
            f"{', '.join(valid)}"
        )
    return cls(task, **options)


def check_modes(task: str, names: Any, kind: str) -> list[str]:
    """Validate a list of ``kind`` ("failure" or "benign") names for ``task``; keep order."""
    valid = failure_modes(task) if kind == "failure" else benign_modes(task, opt_in=True)
    out: list[str] = []
    for n in names:
        if n not in valid:
            label = "failure mode" if kind == "failure" else "benign variation"
            raise UnknownNameError(
                f"{'unknown' if n not in (FAILURES if kind == 'failure' else BENIGN) else 'not applicable'} "
                f"{label} {n!r} for task {task!r}; valid: {', '.join(valid)}"
            )
        if n not in out:
            out.append(n)
    return out
