"""The stress distribution for learned policies (issue #19 item 5): benign variations, physics, layout, belt.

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
  slippery object);

and the scene's own draws are widened through the scene hook :class:`sim_tasks.scene.SceneStress`
(it rides in the episode's variation, so the scene compiled for the episode carries it, and
the scene's ``sample`` applies it, drawing from the scene rng alone):

* a wider initial layout, ``layout`` = :data:`LAYOUT_SPREAD` (1.5): table_setting's start-slot
  jitter ±3 cm (nominal ±2) and workspace shift ±6 cm (±4), each slot 1 cm further out so no
  two objects start closer than nominally; conveyor_sorting's lateral spread ±7.5 cm (±5) and
  the first item up to 2 cm closer to the pick region;
* the belt speed (conveyor_sorting): the scene's drawn speed (0.06-0.10 m/s) times a factor
  log-uniform in :data:`BELT_RANGE` ([0.75, 2], drawn from the episode's seed), a range in
  which the scripted expert still sorts both items (docs/gym.md, "The stress distribution").

``meta["stress"]`` records every factor: ``mass``, ``friction``, and those of the scene's
:attr:`~sim_tasks.scene.Scene.stress_factors` (``layout``, ``belt_speed``).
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
from sim_tasks.mjcf import EditChain, SceneVariation, merge_variations
from sim_tasks.scene import SceneStress

from .registry import DEFAULT_BENIGN, benign_modes
from .wrappers import InjectFailure

MASS_RANGE = (0.5, 4.0)  # log-uniform factor
FRICTION_RANGE = (0.25, 1.0)  # uniform factor of the sliding friction
LAYOUT_SPREAD = 1.5  # SceneStress.layout: the scenes' layout ranges widened by half
BELT_RANGE = (0.75, 2.0)  # log-uniform factor on the drawn belt speed (expert: 20/20 at 0.5-2)
_STREAM = 0x5745  # the physics draw's rng stream, next to the scene seed
_SCENE_STREAM = 0x5746  # the scene factors' stream (the physics draws stay what they were)

__all__ = [
    "BELT_RANGE",
    "FRICTION_RANGE",
    "LAYOUT_SPREAD",
    "MASS_RANGE",
    "MassFriction",
    "Stress",
    "sample_physics",
    "sample_scene_stress",
]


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


def sample_scene_stress(
    seed: int,
    layout: float = LAYOUT_SPREAD,
    belt: tuple[float, float] | None = BELT_RANGE,
) -> SceneStress:
    """The scene hook's factors for scene ``seed`` (deterministic): ``layout`` as given, the
    belt factor log-uniform in ``belt`` (1 when None)."""
    f = 1.0
    if belt is not None:
        lo, hi = belt
        if not (0.0 < lo <= hi and math.isfinite(hi)):
            raise SimError(f"stress: belt range must be 0 < lo <= hi, got {belt!r}")
        rng = np.random.default_rng([int(seed), _SCENE_STREAM])
        f = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    return SceneStress(layout=float(layout), belt_speed=f)


class Stress(gym.Wrapper[Any, Any, Any, Any]):
    """Run every episode under the stress distribution (module docstring).

    ``reset(seed=s)`` sets the env's model variation to :func:`sample_physics` of ``s`` and
    the scene hook :func:`sample_scene_stress` of ``s`` (the env's own ``variation`` kept and
    merged in), then the benign injectors draw theirs (an
    :class:`~failure_injectors.wrappers.InjectFailure` without a failure mode, inside this
    wrapper). The finished Episode's ``meta["stress"]`` lists the factors; ``benign`` names the
    variations.

    Args:
        env: A WatchdogEnv (possibly wrapped).
        benign: The benign variations applied to every episode (default: the generator's).
        layout: The scenes' layout widening (1: the nominal layout).
        belt: The belt-speed factor's log-uniform range (None: the nominal belt).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        benign: Sequence[str] | None = None,
        layout: float = LAYOUT_SPREAD,
        belt: tuple[float, float] | None = BELT_RANGE,
    ) -> None:
        u = unwrapped_env(env)
        names = DEFAULT_BENIGN if benign is None else tuple(benign)
        names = tuple(b for b in names if b in benign_modes(u.task, opt_in=True))
        factors = u.base_scene.stress_factors
        self._layout = float(layout) if "layout" in factors else 1.0
        self._belt = belt if "belt_speed" in factors else None
        sample_scene_stress(0, self._layout, self._belt)  # a bad range fails here, in one line
        super().__init__(InjectFailure(env, None, benign=names))
        self._base = u.variation
        self._objects = tuple(u.base_scene.objects)
        self.physics: MassFriction | None = None
        self.scene_stress: SceneStress | None = None
        u.finish_hooks.append(self._note)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        u = unwrapped_env(self.env)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        self.physics = sample_physics(self._objects, seed)
        self.scene_stress = sample_scene_stress(seed, self._layout, self._belt)
        edit: Any = self.physics
        if not self.scene_stress.is_identity:
            edit = EditChain((self.physics, self.scene_stress))
        phys = SceneVariation(edit=edit)
        u.variation = phys if self._base is None else _merged(self._base, phys)
        return self.env.reset(seed=seed, options=options)

    def _note(self, ep: Any) -> Any:
        meta = dict(ep.meta)
        assert self.physics is not None and self.scene_stress is not None
        meta["stress"] = {
            "mass": {o: m for o, m, _ in self.physics.scales},
            "friction": {o: f for o, _, f in self.physics.scales},
        }
        factors = unwrapped_env(self.env).base_scene.stress_factors
        if "layout" in factors:
            meta["stress"]["layout"] = self.scene_stress.layout
        if "belt_speed" in factors:
            meta["stress"]["belt_speed"] = self.scene_stress.belt_speed
        return ep.replace(meta=meta)


def _merged(a: SceneVariation, b: SceneVariation) -> SceneVariation:
    out = merge_variations([a, b])
    assert out is not None
    return out
