"""The stress distribution for learned policies (issue #19 item 5): benign variations plus physics.

A policy's natural failures are studied under the nominal distribution and under *stress*:
every episode gets the default benign variations of ``watchdog generate`` (a distractor, a
camera shift, a lighting change: :data:`failure_injectors.DEFAULT_BENIGN`, their parameters
drawn by the injectors exactly as :class:`~failure_injectors.wrappers.InjectFailure` draws
them) and, on top, each object's mass and friction scaled by factors drawn from the episode's
seed (:func:`sample_physics`):

* mass: log-uniform in [0.5, 4] x (a heavier object sags in the grasp weld and lands harder);
* friction: uniform in [0.25, 1] x the sliding friction, with the object's geoms given contact
  priority so that *their* friction is used against the table and the fingers (MuJoCo otherwise
  takes the larger of the two geoms' frictions, and the table's and fingers' would hide a
  slippery object).

Not in it (they need a scene hook the scenes do not have yet, see docs/gym.md): wider initial
layouts (the start slots are drawn inside ``Scene.sample``) and the belt speed (the belt's
``surfacevel`` is written by the conveyor scene's own XML builder).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sim_tasks.envs.env import unwrapped_env
from sim_tasks.errors import SimError
from sim_tasks.mjcf import SceneVariation, merge_variations

from .registry import DEFAULT_BENIGN, benign_modes
from .wrappers import InjectFailure

MASS_RANGE = (0.5, 4.0)  # log-uniform factor
FRICTION_RANGE = (0.25, 1.0)  # uniform factor of the sliding friction
_STREAM = 0x5745  # the physics draw's rng stream, next to the scene seed

__all__ = ["FRICTION_RANGE", "MASS_RANGE", "MassFriction", "Stress", "sample_physics"]


@dataclasses.dataclass(frozen=True)
class MassFriction:
    """Scale bodies' geom masses and sliding friction (a hashable ``SceneVariation.edit``).

    Attributes:
        scales: ``(body, mass factor, friction factor)`` triples.
    """

    scales: tuple[tuple[str, float, float], ...]

    def __call__(self, spec: Any) -> None:
        for name, m, mu in self.scales:
            body = spec.body(name)
            if body is None:
                raise SimError(f"stress edit: the scene has no body {name!r}")
            for geom in body.geoms:
                if math.isfinite(geom.mass):
                    geom.mass = geom.mass * m
                geom.density = geom.density * m
                fr = np.asarray(geom.friction, float)
                geom.friction = [fr[0] * mu, fr[1], fr[2]]
                geom.priority = 1  # its own friction decides its contacts (module docstring)


def sample_physics(objects: Sequence[str], seed: int) -> MassFriction:
    """Per-object mass and friction factors drawn from scene ``seed`` (deterministic)."""
    rng = np.random.default_rng([int(seed), _STREAM])
    lo, hi = np.log(MASS_RANGE[0]), np.log(MASS_RANGE[1])
    mass = np.exp(rng.uniform(lo, hi, size=len(objects)))
    fric = rng.uniform(*FRICTION_RANGE, size=len(objects))
    return MassFriction(
        tuple((o, float(m), float(f)) for o, m, f in zip(objects, mass, fric, strict=True))
    )


class Stress(gym.Wrapper[Any, Any, Any, Any]):
    """Run every episode under the stress distribution (module docstring).

    ``reset(seed=s)`` sets the env's model variation to :func:`sample_physics` of ``s`` (the
    env's own ``variation`` kept and merged in), then the benign injectors draw theirs (an
    :class:`~failure_injectors.wrappers.InjectFailure` without a failure mode, inside this
    wrapper). The finished Episode's ``meta["stress"]`` lists the factors; ``benign`` names the
    variations.

    Args:
        env: A WatchdogEnv (possibly wrapped).
        benign: The benign variations applied to every episode (default: the generator's).
    """

    def __init__(self, env: gym.Env[Any, Any], benign: Sequence[str] | None = None) -> None:
        u = unwrapped_env(env)
        names = DEFAULT_BENIGN if benign is None else tuple(benign)
        names = tuple(b for b in names if b in benign_modes(u.task, opt_in=True))
        super().__init__(InjectFailure(env, None, benign=names))
        self._base = u.variation
        self._objects = tuple(u.base_scene.objects)
        self.physics: MassFriction | None = None
        u.finish_hooks.append(self._note)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        u = unwrapped_env(self.env)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        self.physics = sample_physics(self._objects, seed)
        phys = SceneVariation(edit=self.physics)
        u.variation = phys if self._base is None else _merged(self._base, phys)
        return self.env.reset(seed=seed, options=options)

    def _note(self, ep: Any) -> Any:
        meta = dict(ep.meta)
        assert self.physics is not None
        meta["stress"] = {
            "mass": {o: m for o, m, _ in self.physics.scales},
            "friction": {o: f for o, _, f in self.physics.scales},
        }
        return ep.replace(meta=meta)


def _merged(a: SceneVariation, b: SceneVariation) -> SceneVariation:
    out = merge_variations([a, b])
    assert out is not None
    return out
