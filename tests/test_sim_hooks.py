"""Injector hooks: plan edits, step callbacks, model variations, separate RNG streams."""

from __future__ import annotations

import numpy as np
import pytest

import sim_tasks
from sim_tasks import Distractor, PickPlace, Plan, SceneVariation, SimError


@pytest.fixture(scope="module")
def table() -> sim_tasks.Scene:
    return sim_tasks.make_scene("table_setting")


@pytest.fixture(scope="module")
def sorting() -> sim_tasks.Scene:
    return sim_tasks.make_scene("conveyor_sorting")


SEED = 7


@pytest.fixture(scope="module")
def table_nominal(table):
    return sim_tasks.rollout(table, SEED)


@pytest.fixture(scope="module")
def sorting_nominal(sorting):
    return sim_tasks.rollout(sorting, SEED)


def _grasp_order(ep) -> list[str]:
    return [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]


# ------------------------------------------------------------------ plan data structure
def test_plan_edits_in_place() -> None:
    tasks = [PickPlace(o, (i * 0.1, 0.0, 0.0), label=o) for i, o in enumerate("abc")]
    plan = Plan(tasks, home=(0, 0, 0.3), hover_height=0.2)
    assert plan.offset_target("b", (0.05, 0.0)) is plan
    assert plan.task("b").target == pytest.approx((0.15, 0.0, 0.0))
    plan.swap_targets("a", "c")
    assert plan.task("a").target == (0.2, 0.0, 0.0) and plan.task("a").label == "c"
    plan.reorder(["c", "a", "b"]).remove("a")
    assert plan.objects == ["c", "b"]
    for bad in (lambda: plan.task("zz"), lambda: plan.reorder(["c"]), lambda: plan.remove("a")):
        with pytest.raises(SimError) as err:
            bad()
        assert "\n" not in str(err.value)
    with pytest.raises(SimError):
        PickPlace("a", (0.0, float("nan"), 0.0))
    with pytest.raises(SimError):
        PickPlace("a", (0.0, 0.0, 0.0), release="throw")  # type: ignore[arg-type]


def test_plan_hook_with_unknown_object_fails(table) -> None:
    def hook(plan, scene):
        plan.tasks.append(PickPlace("spoon", (0.0, 0.0, 0.01)))

    with pytest.raises(SimError, match="spoon"):
        sim_tasks.rollout(table, 0, plan_hook=hook)


def test_identity_hooks_keep_the_episode(table, table_nominal) -> None:
    ep = sim_tasks.rollout(
        table, SEED, plan_hook=lambda p, s: None, step_callbacks=[lambda k, c: None]
    )
    assert ep.digest() == table_nominal.digest()


# ------------------------------------------------------------------ failure-style edits
def test_misplacement(table, table_nominal) -> None:
    ep = sim_tasks.rollout(
        table, SEED, plan_hook=lambda p, s: p.offset_target("fork", (0.0, -0.08))
    )
    assert table_nominal.meta["success"]
    assert ep.meta["success_breakdown"] == {
        "plate": True,
        "fork": False,
        "knife": True,
        "glass": True,
    }
    drift = ep.world_positions[-1, 1, :2] - table_nominal.world_positions[-1, 1, :2]
    np.testing.assert_allclose(drift, (0.0, -0.08), atol=0.01)
    # identical until the fork's carry starts
    n = min(ep.T, table_nominal.T)
    same = np.all(ep.world_positions[:n] == table_nominal.world_positions[:n], axis=(1, 2))
    assert same[:30].all() and not same.all()


def test_swap(table) -> None:
    ep = sim_tasks.rollout(table, SEED, plan_hook=lambda p, s: p.swap_targets("fork", "knife"))
    b = ep.meta["success_breakdown"]
    assert not b["fork"] and not b["knife"] and b["plate"] and b["glass"]
    fork, knife = ep.world_positions[-1, 1], ep.world_positions[-1, 2]
    assert fork[0] > knife[0]  # fork ended right of the knife


def test_missed_object(table, table_nominal) -> None:
    ep = sim_tasks.rollout(table, SEED, plan_hook=lambda p, s: p.remove("glass"))
    assert _grasp_order(ep) == ["plate", "fork", "knife"]
    assert not ep.meta["success_breakdown"]["glass"]
    np.testing.assert_allclose(ep.world_positions[-1, 3], ep.world_positions[0, 3], atol=1e-3)
    assert ep.T < table_nominal.T


def test_order_violation(table) -> None:
    order = ["fork", "plate", "knife", "glass"]
    ep = sim_tasks.rollout(table, SEED, plan_hook=lambda p, s: p.reorder(order))
    assert _grasp_order(ep) == order
    assert ep.meta["success"]  # final state fine; only the order is wrong


def test_wrong_bin_and_bin_swap(sorting) -> None:
    def wrong(plan, scene):
        plan.set_target("can", scene.bins["plastic_bin"], label="bin:plastic_bin")

    ep = sim_tasks.rollout(sorting, SEED, plan_hook=wrong)
    assert ep.meta["success_breakdown"] == {"plastic": True, "can": False}
    assert sorting.in_bin("can") == "plastic_bin"
    ep = sim_tasks.rollout(sorting, SEED, plan_hook=lambda p, s: p.swap_targets("plastic", "can"))
    assert ep.meta["success_breakdown"] == {"plastic": False, "can": False}
    assert sorting.in_bin("can") == "plastic_bin" and sorting.in_bin("plastic") == "metal_bin"


def test_missed_item_rides_to_the_end_stop(sorting) -> None:
    ep = sim_tasks.rollout(sorting, SEED, plan_hook=lambda p, s: p.remove("plastic"))
    assert not ep.meta["success_breakdown"]["plastic"]
    final = ep.world_positions[-1, 0]
    assert final[0] > ep.world_positions[0, 0, 0] + 0.2  # carried downstream
    assert ep.valid[:, 0].all()  # and still in view


# ------------------------------------------------------------------ step callbacks
def test_drop_mid_carry(table, table_nominal) -> None:
    fired = []

    def drop(step, ctx):
        ph = ctx.phase
        if not fired and ph.carrying == "knife" and step - ph.step > 20:
            assert ctx.controller.drop() == "knife"
            ctx.mark("injected_drop", obj="knife")
            fired.append(ctx.frame)

    ep = sim_tasks.rollout(table, SEED, step_callbacks=[drop])
    assert len(fired) == 1
    assert not ep.meta["success_breakdown"]["knife"]
    assert ep.meta["success_breakdown"]["glass"]  # the script carries on
    marks = [e for e in ep.meta["events"] if e["event"] == "injected_drop"]
    assert marks and marks[0]["frame"] == fired[0]
    k = fired[0]
    np.testing.assert_array_equal(ep.world_positions[:k], table_nominal.world_positions[:k])
    # the knife falls to the table within a few frames of the drop
    assert ep.world_positions[k + 5, 2, 2] < 0.02 < table_nominal.world_positions[k + 5, 2, 2]
    assert ep.proprio is not None and ep.proprio[k + 2, 5] == 0.0  # holding flag cleared


def test_phase_is_queryable(sorting) -> None:
    seen: set[tuple[str | None, str]] = set()
    sim_tasks.rollout(
        sorting, 1, step_callbacks=[lambda k, c: seen.add((c.phase.obj, c.phase.name))]
    )
    for obj in ("plastic", "can"):
        for name in ("approach", "descend", "close", "lift", "carry", "release"):
            assert (obj, name) in seen
    assert (None, "home") in seen


# ------------------------------------------------------------------ model variations
def test_far_distractor_keeps_physics_bit_identical(table, table_nominal) -> None:
    v = SceneVariation(
        distractors=(Distractor("box", size=(0.05, 0.05, 0.05), pos=(0.0, 0.6, 0.05)),)
    )
    ep = sim_tasks.rollout(table, SEED, variation=v)
    assert ep.benign == ("distractor",)
    np.testing.assert_array_equal(ep.world_positions, table_nominal.world_positions)
    np.testing.assert_array_equal(ep.actions, table_nominal.actions)
    assert ep.meta["variation"]["distractors"][0]["name"] == "box"


def test_camera_shift_moves_pixels_not_physics(sorting, sorting_nominal) -> None:
    ep = sim_tasks.rollout(
        sorting, SEED, variation=SceneVariation(camera_shift=(0.05, -0.03, 0.02))
    )
    np.testing.assert_array_equal(ep.world_positions, sorting_nominal.world_positions)
    shift = np.abs(ep.positions - sorting_nominal.positions).mean()
    assert 1.0 < shift < 40.0
    assert ep.meta["camera"]["position"] != sorting_nominal.meta["camera"]["position"]


def test_bad_variation_is_one_line() -> None:
    with pytest.raises(SimError) as err:
        SceneVariation(camera_shift=(0.0, 1.0))  # type: ignore[arg-type]
    assert "camera_shift" in str(err.value)
    with pytest.raises(SimError):
        Distractor("x", shape="torus")


def test_model_edit_callback(table) -> None:
    def heavier_lights(spec) -> None:
        for light in spec.lights:
            light.diffuse = [0.9, 0.9, 0.9]

    scene = table.with_variation(SceneVariation(edit=heavier_lights))
    assert scene is not table and np.allclose(scene.model.light_diffuse, 0.9)
    assert table.with_variation(SceneVariation(edit=heavier_lights)) is scene  # cached


# ------------------------------------------------------------------ RNG streams
def test_injector_rng_does_not_touch_scene_sampling(table, table_nominal) -> None:
    """An injector drawing from its own stream leaves the scene's sampling unchanged."""
    inj_rng = np.random.default_rng([SEED, 1])
    offsets = []

    def hook(plan, scene):
        offsets.append(inj_rng.uniform(-0.1, 0.1, size=2))
        return plan  # no edit: only consume randomness

    ep = sim_tasks.rollout(table, SEED, plan_hook=hook)
    assert offsets and ep.meta["params"] == table_nominal.meta["params"]
    assert ep.digest() == table_nominal.digest()
