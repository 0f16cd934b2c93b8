"""The stress distribution's scene hook (issue #19 item 5): wider layouts and the belt speed.

The hook (:class:`sim_tasks.scene.SceneStress`, carried in a variation's edits) must change the
scene as claimed (the belt's ``surfacevel`` in the compiled model, the items riding at it; the
layouts' spread over seeds), be deterministic in the seed, and leave every nominal draw alone
(the pinned digests are checked by tests/test_embodiments.py and the v1-ci suite).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import sim_tasks
import sim_tasks.envs as E
from failure_injectors.stress import (
    BELT_RANGE,
    LAYOUT_SPREAD,
    MassFriction,
    Stress,
    sample_physics,
    sample_scene_stress,
)
from sim_tasks.mjcf import EditChain, SceneVariation
from sim_tasks.rollout import scene_rng
from sim_tasks.scene import SceneStress, scene_stress

SIZE = (48, 64)
SEEDS = range(300)


def _stressed(task: str, **kw: float) -> sim_tasks.Scene:
    return sim_tasks.make_scene(task).with_variation(SceneVariation(edit=SceneStress(**kw)))


def _starts(scene: sim_tasks.Scene, seeds=SEEDS) -> np.ndarray:
    """(S, n_objects, 2) start xy per seed (``sample`` only: no physics)."""
    return np.array(
        [[scene.sample(scene_rng(s))["start"][o][:2] for o in scene.objects] for s in seeds]
    )


@pytest.mark.parametrize("task", ["table_setting", "conveyor_sorting"])
def test_hook_is_off_by_default_and_identity_draws_nominally(task: str) -> None:
    base = sim_tasks.make_scene(task)
    assert base.stress is None
    ident = _stressed(task)  # a SceneStress with every factor 1
    assert ident.stress == SceneStress() and ident is not base
    for s in (0, 7, 123):
        assert ident.sample(scene_rng(s)) == base.sample(scene_rng(s))
    # the physics edit alone (the old stress distribution) does not turn the hook on
    phys = base.with_variation(SceneVariation(edit=sample_physics(base.objects, 3)))
    assert phys.stress is None


def test_conveyor_belt_speed_factor_reaches_the_model_and_the_items() -> None:
    base = sim_tasks.make_scene("conveyor_sorting")
    fast = _stressed("conveyor_sorting", belt_speed=1.4)
    belt = base.model.geom("belt").id
    for s in (2, 11):
        p0, p1 = base.reset(scene_rng(s)), fast.reset(scene_rng(s))
        assert p1["belt_speed"] == pytest.approx(1.4 * p0["belt_speed"])
        assert fast.model.geom_surfacevel[belt][0] == pytest.approx(p1["belt_speed"])
        assert base.model.geom_surfacevel[belt][0] == pytest.approx(p0["belt_speed"])
        # the rest of the draw is the nominal one (the layout factor is 1)
        assert p1["start"] == p0["start"] and p1["order"] == p0["order"]
        first = p1["order"][0]
        assert p1["arrival_s"][first] == pytest.approx(p0["arrival_s"][first] / 1.4)
        # the items ride the belt at its speed: the surface velocity is what moves them
        for _ in range(60):  # 1 s
            fast.step()
        vx = fast.body_linvel(first)[0]
        assert vx == pytest.approx(p1["belt_speed"], rel=0.05)


def test_table_layout_is_wider_and_no_tighter() -> None:
    nom = _starts(sim_tasks.make_scene("table_setting"))
    wide = _starts(_stressed("table_setting", layout=1.5))
    # the arrangement's centre (mean over the 4 objects: slots' centre + shift + mean jitter)
    c_nom, c_wide = nom.mean(axis=1), wide.mean(axis=1)
    centre = np.array([0.25, 0.0])  # the start slots' centre
    assert np.abs(c_nom - centre).max() <= 0.04 + 0.02
    assert c_wide.std(axis=0).min() > 1.3 * c_nom.std(axis=0).max()
    # objects start further out: nominally at most 8 + 2 + 4 cm from the centre in x
    assert np.abs(nom[..., 0] - centre[0]).max() <= 0.14
    assert np.abs(wide[..., 0] - centre[0]).max() > 0.145
    # no two objects start closer than the nominal bound (slots 16 cm apart, jitter 2 cm)

    def closest(x: np.ndarray) -> float:
        return min(
            float(np.linalg.norm(x[:, i] - x[:, j], axis=1).min())
            for i, j in itertools.combinations(range(4), 2)
        )

    assert closest(wide) >= 0.16 - 2 * 0.02 - 1e-9
    assert closest(nom) >= 0.16 - 2 * 0.02 - 1e-9
    # the targets move with the (wider) shift, relations kept
    sc = _stressed("table_setting", layout=1.5)
    g = np.array([[sc.sample(scene_rng(s))["goal"][o][:2] for o in sc.objects] for s in SEEDS])
    rel = g[:, 1] - g[:, 0]  # fork relative to the plate: -11.5 cm in x, up to placement noise
    assert np.abs(rel - [-0.115, 0.0]).max() <= 2 * 0.008 + 1e-9
    assert np.abs(g[:, 0] - [-0.12, 0.02]).max() > 0.05  # beyond the nominal 4 cm (+8 mm)


def test_conveyor_layout_is_wider() -> None:
    base = sim_tasks.make_scene("conveyor_sorting")
    wide = _stressed("conveyor_sorting", layout=1.5)
    ys_nom = _starts(base)[..., 1]
    ys = _starts(wide)[..., 1]
    assert np.abs(ys_nom).max() <= 0.05 and np.abs(ys).max() > 0.06
    assert np.abs(ys).max() <= 0.075  # the can still clears the rails
    assert ys.std() > 1.3 * ys_nom.std()
    first = np.array([max(wide.sample(scene_rng(s))["start"][o][0] for o in wide.objects)
                      for s in SEEDS])  # fmt: skip
    assert first.max() > -0.19 and first.max() <= -0.17


def test_scene_stress_draw_is_deterministic_and_in_range() -> None:
    a, b, c = sample_scene_stress(5), sample_scene_stress(5), sample_scene_stress(6)
    assert a == b and a != c and hash(a) == hash(b)
    assert a.layout == LAYOUT_SPREAD
    fs = [sample_scene_stress(s).belt_speed for s in range(200)]
    assert BELT_RANGE[0] <= min(fs) and max(fs) <= BELT_RANGE[1]
    # log-uniform: the median is near the geometric mean of the range
    assert np.median(fs) == pytest.approx(np.sqrt(BELT_RANGE[0] * BELT_RANGE[1]), rel=0.08)
    assert sample_scene_stress(5, layout=1.0, belt=None) == SceneStress()


def test_bad_factors_fail_in_one_line() -> None:
    with pytest.raises(sim_tasks.SimError, match="layout must be in"):
        SceneStress(layout=0.5)
    with pytest.raises(sim_tasks.SimError, match="belt_speed must be in"):
        SceneStress(belt_speed=float("nan"))
    two = SceneVariation(edit=EditChain((SceneStress(layout=1.2), SceneStress(belt_speed=2.0))))
    with pytest.raises(sim_tasks.SimError, match="2 SceneStress edits"):
        scene_stress(two)
    env = E.WatchdogEnv("conveyor_sorting", image_size=SIZE, max_frames=5)
    with pytest.raises(sim_tasks.SimError, match="belt range"):
        Stress(env, belt=(1.5, 0.75))


def test_stress_env_draws_the_scene_factors_per_seed() -> None:
    env = Stress(E.WatchdogEnv("conveyor_sorting", image_size=SIZE, max_frames=30))
    ep = E.run_episode(env, E.ExpertPolicy(), seed=4)
    want = sample_scene_stress(4)
    st = ep.meta["stress"]
    assert st["belt_speed"] == want.belt_speed and st["layout"] == LAYOUT_SPREAD
    assert st["mass"] == {o: m for o, m, _ in sample_physics(("plastic", "can"), 4).scales}
    nominal = sim_tasks.make_scene("conveyor_sorting").sample(scene_rng(4))["belt_speed"]
    assert ep.meta["params"]["belt_speed"] == pytest.approx(nominal * want.belt_speed)
    assert env.unwrapped.scene.stress == want  # the episode's scene carries the hook
    again = E.run_episode(env, E.ExpertPolicy(), seed=4)
    other = E.run_episode(env, E.ExpertPolicy(), seed=5)
    assert again.digest() == ep.digest() != other.digest()
    assert again.meta["stress"] == st != other.meta["stress"]
    # the table has no belt: its record has the layout factor only
    tab = Stress(E.WatchdogEnv("table_setting", image_size=SIZE, max_frames=5))
    tep = E.run_episode(tab, E.ExpertPolicy(), seed=4)
    assert tep.meta["stress"]["layout"] == LAYOUT_SPREAD and "belt_speed" not in tep.meta["stress"]
    # layout 1 and no belt range: the physics-only distribution of before
    old = Stress(E.WatchdogEnv("conveyor_sorting", image_size=SIZE, max_frames=5), layout=1.0,
                 belt=None)  # fmt: skip
    oep = E.run_episode(old, E.ExpertPolicy(), seed=4)
    assert old.unwrapped.scene.stress is None
    assert oep.meta["params"]["belt_speed"] == nominal
    assert set(oep.meta["stress"]) == {"mass", "friction", "layout", "belt_speed"}
    assert isinstance(old.unwrapped.variation.edit, MassFriction)
