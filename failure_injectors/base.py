"""The Injector protocol, shared helpers, and the typed errors of failure injection.

An injector (AHA FailGen in spirit) turns a nominal episode of a scene into a failure or a
benign variation of it. It works in three stages, all deterministic given its parameters:

1. ``sample(rng, scene, plan)``: draw every parameter from ``rng`` (the injector's own stream,
   never the scene's), looking at the episode's *initial* state (``scene`` just after
   ``reset``) and its nominal ``plan``. Returns JSON-serialisable params.
2. ``hooks(params)``: the rollout hooks that realise the params: a plan edit applied before the
   rollout, step callbacks that act at a given control step, and/or a model variation.
3. ``check(episode, params)``: after the rollout, why the injection did *not* have its intended
   effect (a misplacement that still landed within tolerance, a drop that landed in place), or
   None when it did. A failed check means the episode would be mislabelled: the caller resamples.

``affected(params)`` names the entities the injection acts on, the ground truth of failure
localisation (issue #22): ``make_episode`` records it as ``meta["injection"]["affected"]``.
Benign variations affect none (``[]``): they change no entity's physics.

Injectors never touch ``np.random`` globals; :func:`injector_rng` gives each (seed, injector,
attempt) its own stream, stream 1 of the seed (the scene uses stream 0).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, UnknownNameError, WatchdogError

INJECTOR_STREAM = 1  # injectors draw from np.random.default_rng([seed, INJECTOR_STREAM, ...])

Kind = Literal["failure", "benign"]
PlanHook = Callable[[Any, Any], Any]
StepCallback = Callable[[int, Any], None]


class InjectionError(WatchdogError, RuntimeError):
    """An injection had no (or the wrong) effect, or a nominal/benign episode failed its task.

    Attributes:
        reason: Short machine-readable reason, e.g. ``"misplacement: fork still at its goal"``.
        retry: ``"injector"`` when new injector params (the next attempt) may help, ``"scene"``
            when the scene seed itself is unusable (its nominal twin fails the task).
    """

    def __init__(self, message: str, *, reason: str, retry: Literal["injector", "scene"]) -> None:
        super().__init__(message)
        self.reason = reason
        self.retry = retry

    def __reduce__(self) -> tuple[Any, ...]:  # picklable across process / Ray workers
        return (_rebuild_injection_error, (str(self), self.reason, self.retry))


def _rebuild_injection_error(message: str, reason: str, retry: Any) -> InjectionError:
    return InjectionError(message, reason=reason, retry=retry)


def name_code(name: str) -> int:
    """A stable 32-bit code of a mode name (seeds must not depend on Python's hash salt)."""
    return zlib.crc32(name.encode("utf-8"))


def injector_rng(seed: int, name: str, attempt: int = 0) -> np.random.Generator:
    """The generator injector ``name`` draws from for episode ``seed`` at ``attempt``.

    Stream ``[seed, 1, code(name), attempt]``: disjoint from the scene's ``[seed, 0]`` so the
    scene is the same with and without injection, and per injector so a benign variation's
    params do not change when a failure is injected alongside it.
    """
    return np.random.default_rng([int(seed), INJECTOR_STREAM, name_code(name), int(attempt)])


@dataclasses.dataclass(frozen=True)
class Hooks:
    """What an injector hands the rollout.

    Attributes:
        plan_hook: ``fn(plan, scene)`` editing the nominal plan in place before the rollout.
        step_callbacks: ``cb(step, ctx)`` run every control step (see ``sim_tasks.StepContext``).
        variation: Model changes (a ``sim_tasks.SceneVariation``) the scene is rebuilt with.
    """

    plan_hook: PlanHook | None = None
    step_callbacks: tuple[StepCallback, ...] = ()
    variation: Any = None


@runtime_checkable
class Injector(Protocol):
    """A failure mode or a benign variation for one task (see module docstring)."""

    name: ClassVar[str]
    kind: ClassVar[Kind]
    tasks: ClassVar[tuple[str, ...]]
    task: str

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        """Draw the params for this episode (JSON-serialisable)."""
        ...

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        """The rollout hooks realising ``params``."""
        ...

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        """Why the injection did not take effect on ``episode``, or None if it did."""
        ...

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The entity names the injection acts on (``[]`` for a benign variation)."""
        ...


def _range(name: str, value: Any, lo_bound: float, hi_bound: float) -> tuple[float, float]:
    """Validate a (lo, hi) option within [lo_bound, hi_bound]."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected (lo, hi), got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo_bound <= lo <= hi <= hi_bound):
        raise ConfigError(
            f"{name}: range ({lo}, {hi}) must satisfy {lo_bound} <= lo <= hi <= {hi_bound}"
        )
    return lo, hi


class BaseInjector:
    """Common constructor and defaults: no hooks, check = the task outcome matches the kind.

    Subclasses set ``name``, ``kind``, ``tasks`` and ``options`` (option name -> default per
    task, or one default for all tasks) and override what they need.

    Args:
        task: The scene name the injector works on.
        **options: Overrides of ``options`` (e.g. ``magnitude=(0.05, 0.08)``).

    Raises:
        UnknownNameError: the injector does not apply to ``task``.
        ConfigError: an unknown option name.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ()
    options: ClassVar[Mapping[str, Any]] = {}
    #: A benign variation that changes physics (``object_size``): ``make_episode`` then checks
    #: only its task outcome, not bit-identity with the plain nominal episode.
    changes_physics: ClassVar[bool] = False

    def __init__(self, task: str, **options: Any) -> None:
        if task not in self.tasks:
            raise UnknownNameError(
                f"{self.kind} {self.name!r} does not apply to task {task!r}; it applies to: "
                f"{', '.join(self.tasks)}"
            )
        self.task = task
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise ConfigError(
                f"{self.kind} {self.name!r}: unknown option(s) {unknown}; options: "
                f"{sorted(self.options) or 'none'}"
            )
        self.config: dict[str, Any] = {}
        for key, default in self.options.items():
            if isinstance(default, Mapping):
                default = default[task]
            self.config[key] = options.get(key, default)
        self.validate()

    def validate(self) -> None:
        """Check ``self.config``; raise :class:`ConfigError` naming the bad option."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(task={self.task!r}, **{self.config!r})"

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        return {}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        return Hooks()

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The entities the injection acts on: none for a benign variation (visual only).

        Every failure mode overrides this; a new one that forgets would silently record no
        ground truth, so the default refuses.
        """
        if self.kind == "failure":
            raise NotImplementedError(f"failure mode {self.name!r} does not name its entities")
        return []

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        ok = bool(episode.meta["outcome"]["task_success"])
        if self.kind == "failure" and ok:
            return f"{self.name}: the task still succeeded"
        if self.kind == "benign" and not ok:
            return f"{self.name}: the task failed"
        return None


def breakdown(episode: Episode) -> Mapping[str, bool]:
    """Per-object final-state success of a made episode (``meta["outcome"]["breakdown"]``)."""
    return episode.meta["outcome"]["breakdown"]


def pick(rng: np.random.Generator, items: Sequence[str]) -> str:
    """One of ``items``, uniformly."""
    return str(items[int(rng.integers(len(items)))])
