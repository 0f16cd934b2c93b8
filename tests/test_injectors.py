"""Failure injectors: exact onsets vs the nominal twin, labels, task checks, determinism.

Physics-only rollouts; one episode per task x mode (built through the generator's job runner,
so resampling is exercised as in a real dataset), plus its nominal twin.
"""

from __future__ import annotations

import numpy as np
import pytest

import failure_injectors as fi
from failure_injectors.generate import GenConfig, Job, run_job
from watchdog.core.errors import ConfigError, UnknownNameError

FIELDS = ("positions", "valid", "world_positions", "actions", "proprio")
CASES = [
    (task, mode)
    for task in fi.TASKS
    for mode in ("nominal", *fi.benign_modes(task), *fi.failure_modes(task))
]
FAILURE_CASES = [(t, m) for t, m in CASES if m in fi.FAILURES]
IDS = [f"{t}-{m}" for t, m in CASES]


class Made:
    """An accepted episode of one task x mode, its nominal twin, and a repeat of it."""

    def __init__(self, task: str, mode: str) -> None:
        failure = mode if mode in fi.FAILURES else None
        benign = (mode,) if mode in fi.BENIGN else ()
        res = run_job(
            Job("test", 0, mode, 0, failure, benign), GenConfig(task, 5, "projection", False)
        )
        self.ep = res["episode"]
        self.attempt = self.ep.meta["generation"]["attempt"]
        self.failure, self.benign = failure, benign
        self.twin = fi.make_episode(task, self.ep.seed)  # the plain nominal episode, same seed


@pytest.fixture(scope="module")
def made() -> dict[tuple[str, str], Made]:
    return {case: Made(*case) for case in CASES}


# ------------------------------------------------------------------ registry
def test_registry() -> None:
    assert set(fi.FAILURES) == {
        "misplacement", "swap", "drop", "missed_object", "wrong_bin", "order_violation",
    }  # fmt: skip
    assert fi.DEFAULT_BENIGN == ("distractor", "camera_shift", "lighting")  # + opt-in ones
    assert fi.failure_modes("table_setting") == (
        "misplacement", "swap", "drop", "missed_object", "order_violation",
    )  # fmt: skip
    assert fi.failure_modes("conveyor_sorting") == (
        "misplacement", "swap", "drop", "missed_object", "wrong_bin",
    )  # fmt: skip
    for task in fi.TASKS:
        for name in (*fi.failure_modes(task), *fi.benign_modes(task)):
            inj = fi.make_injector(name, task)
            assert isinstance(inj, fi.Injector) and inj.task == task and inj.name == name


@pytest.mark.parametrize(
    ("name", "task", "needle"),
    [
        ("wrong_bin", "table_setting", "not applicable"),
        ("order_violation", "conveyor_sorting", "not applicable"),
        ("teleport", "table_setting", "unknown"),
    ],
)
def test_unknown_or_inapplicable_mode(name, task, needle) -> None:
    with pytest.raises(UnknownNameError) as err:
        fi.make_injector(name, task)
    msg = str(err.value)
    assert needle in msg and name in msg and "\n" not in msg
    for valid in fi.failure_modes(task):
        assert valid in msg
    with pytest.raises(UnknownNameError, match="kitchen"):
        fi.make_injector("drop", "kitchen")


def test_bad_options_are_one_line() -> None:
    with pytest.raises(ConfigError, match="magnitude"):
        fi.make_injector("misplacement", "table_setting", magnitude=(0.1, 0.05))
    with pytest.raises(ConfigError, match="unknown option"):
        fi.make_injector("drop", "table_setting", height=3)


# ------------------------------------------------------------------ onsets
def test_first_difference() -> None:
    ep = fi.make_episode("conveyor_sorting", 3)
    assert fi.first_difference(ep, ep) is None
    for field, t in (("actions", 40), ("proprio", 7), ("valid", 100)):
        arr = getattr(ep, field).copy()
        arr[t, 0] = 1 - arr[t, 0] if arr.dtype == bool else arr[t, 0] + 1e-12
        assert fi.first_difference(ep, ep.replace(**{field: arr})) == t
        assert fi.first_difference(ep, ep.replace(**{field: arr}), ("positions",)) is None
    assert fi.first_difference(ep, ep.prefix(50)) == 50  # identical prefix, shorter episode


@pytest.mark.parametrize(
    ("task", "mode"), FAILURE_CASES, ids=[f"{t}-{m}" for t, m in FAILURE_CASES]
)
def test_identical_before_onset_and_different_at_it(made, task, mode) -> None:
    m = made[(task, mode)]
    ep, twin = m.ep, m.twin
    k = ep.onset_step
    assert k is not None and 0 < k < ep.T
    assert ep.meta["injection"]["onset_step"] == k
    for f in FIELDS:  # every recorded array, bit for bit, before the onset
        np.testing.assert_array_equal(getattr(ep, f)[:k], getattr(twin, f)[:k], err_msg=f)
    if k < twin.T:
        differs = [f for f in FIELDS if not np.array_equal(getattr(ep, f)[k], getattr(twin, f)[k])]
        assert differs, "nothing differs at the onset frame"
    else:  # the twin ended first: the departure is the injected episode going on
        assert k == twin.T < ep.T
    # and the episodes really diverge afterwards (the final states differ)
    assert ep.T != twin.T or not np.array_equal(ep.world_positions[-1], twin.world_positions[-1])


@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_labels(made, task, mode) -> None:
    m = made[(task, mode)]
    ep = m.ep
    if m.failure is None:
        assert ep.failure == "nominal" and ep.onset_step is None and not ep.labels.any()
        assert ep.benign == m.benign and ep.meta["injection"] is None
        return
    k = ep.onset_step
    assert ep.failure == mode and ep.labels.dtype == np.int8
    assert not ep.labels[:k].any() and ep.labels[k:].all()
    inj = ep.meta["injection"]
    assert inj["kind"] == mode and inj["attempt"] == m.attempt and isinstance(inj["params"], dict)


# ------------------------------------------------------------------ task checks
@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_success_check(made, task, mode) -> None:
    m = made[(task, mode)]
    out = m.ep.meta["outcome"]
    assert out["task_success"] is (m.failure is None)
    assert m.twin.meta["outcome"]["task_success"]
    if m.failure is None:  # benign = visual only: physics bit-identical to the nominal twin
        for f in ("world_positions", "actions", "proprio"):
            np.testing.assert_array_equal(getattr(m.ep, f), getattr(m.twin, f))
        if m.benign:  # ... but the model did change
            assert m.ep.meta["variation"] is not None and m.twin.meta["variation"] is None
        if mode == "camera_shift":
            assert np.abs(m.ep.positions - m.twin.positions).mean() > 1.0  # pixels moved
        return
    p = m.ep.meta["injection"]["params"]
    names = list(m.ep.entity_names)
    final = m.ep.world_positions[-1]
    nominal_final = m.twin.world_positions[-1]
    if mode == "misplacement":
        assert not out["breakdown"][p["obj"]]
        d = final[names.index(p["obj"]), :2] - nominal_final[names.index(p["obj"]), :2]
        if task == "table_setting":  # placed at the offset target (relative to its goal)
            np.testing.assert_allclose(d, p["offset"], atol=0.015)
        else:
            assert out["bins"][p["obj"]] is None  # beside the bin, not in one
    elif mode == "swap":
        a, b = p["pair"]
        assert not out["breakdown"][a] and not out["breakdown"][b]
        if task == "table_setting":
            assert final[names.index("fork"), 0] > final[names.index("knife"), 0]
        else:
            assert out["bins"] == {"plastic": "metal_bin", "can": "plastic_bin"}
    elif mode == "drop":
        assert any(e["event"] == "injected_drop" for e in m.ep.meta["events"])
        assert not out["breakdown"][p["obj"]]
    elif mode == "missed_object":
        assert p["obj"] not in out["picked"] and not out["breakdown"][p["obj"]]
    elif mode == "wrong_bin":
        assert out["bins"][p["obj"]] == p["bin"] != out["goal_bins"][p["obj"]]
    elif mode == "order_violation":
        assert out["picked"] == p["order"] != list(m.twin.meta["outcome"]["picked"])
        assert out["order_ok"] is False
    else:
        pytest.fail(f"no outcome check for failure mode {mode!r}")


def test_order_violation_fails_only_the_order(made) -> None:
    out = made[("table_setting", "order_violation")].ep.meta["outcome"]
    assert out["order_ok"] is False and not out["task_success"]
    assert made[("table_setting", "nominal")].ep.meta["outcome"]["order_ok"] is True


def test_ineffective_injection_raises() -> None:
    # a 0-5 mm offset stays inside the 2.5 cm success tolerance: never a labelled failure
    opts = {"misplacement": {"magnitude": (0.0, 0.005)}}
    with pytest.raises(fi.InjectionError) as err:
        fi.make_episode("table_setting", 1, "misplacement", options=opts)
    assert err.value.retry == "injector" and "misplacement" in err.value.reason


# ------------------------------------------------------------------ determinism and rng streams
@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_same_seed_same_digest(made, task, mode) -> None:
    m = made[(task, mode)]
    again = fi.make_episode(task, m.ep.seed, m.failure, m.benign, attempt=m.attempt)
    assert again.digest() == m.ep.digest()
    assert again.meta["injection"] == m.ep.meta["injection"]
    assert again.meta["benign_params"] == m.ep.meta["benign_params"]
    # injectors draw from their own stream: the scene's sampled params are the twin's
    assert m.ep.meta["params"] == m.twin.meta["params"]


def test_attempts_draw_new_params() -> None:
    scene = fi.get_scene("table_setting")
    scene.reset(__import__("sim_tasks").scene_rng(0))
    plan = scene.make_plan()
    inj = fi.make_injector("misplacement", "table_setting")
    a0 = inj.sample(fi.injector_rng(0, "misplacement", 0), scene, plan.copy())
    a1 = inj.sample(fi.injector_rng(0, "misplacement", 1), scene, plan.copy())
    assert a0 != a1 and a0 == inj.sample(fi.injector_rng(0, "misplacement", 0), scene, plan.copy())
    assert 0.04 <= a0["magnitude"] <= 0.10


def test_failure_and_benign_combine() -> None:
    ep = fi.make_episode("conveyor_sorting", 2, "wrong_bin", ["lighting", "camera_shift"])
    alone = fi.make_episode("conveyor_sorting", 2, None, ["lighting", "camera_shift"])
    assert ep.benign == ("lighting", "camera_shift") and ep.failure == "wrong_bin"
    assert ep.meta["benign_params"] == alone.meta["benign_params"]
    k = ep.onset_step
    np.testing.assert_array_equal(ep.positions[:k], alone.positions[:k])


# ------------------------------------------------------------------ localisation ground truth
# The entities each failure acts on (issue #22), from its params; benign variations: none.
AFFECTED = {
    "misplacement": lambda p: [p["obj"]],
    "swap": lambda p: list(p["pair"]),
    "drop": lambda p: [p["obj"]],
    "missed_object": lambda p: [p["obj"]],
    "wrong_bin": lambda p: [p["obj"]],
    "order_violation": lambda p: [p["moved"], p["before"]],
}


@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_affected_entities_recorded(made, task, mode) -> None:
    ep = made[(task, mode)].ep
    row = ep.summary()
    if mode not in fi.FAILURES:
        assert ep.affected == () and row["affected"] == []
        for name, params in ep.meta["benign_params"].items():
            assert fi.make_injector(name, task).affected(params) == []
        return
    inj = ep.meta["injection"]
    want = AFFECTED[mode](inj["params"])
    assert inj["affected"] == want == list(ep.affected) == row["affected"]
    assert set(want) <= set(ep.entity_names) and "gripper" not in want
    assert len(set(want)) == len(want) == (2 if mode in ("swap", "order_violation") else 1)
    if mode == "order_violation":  # the jumper is picked where the nominal plan picks `before`
        i = inj["params"]["index"]
        assert ep.meta["outcome"]["picked"][i] == want[0]
        assert made[(task, "nominal")].ep.meta["outcome"]["picked"][i] == want[1]
    assert ep.prefix(ep.onset_step).affected == ()  # cut before the onset: nominal, no truth


def _departures(ep, twin, tol: float = 1e-3) -> dict[str, int]:
    """First step each entity's world position is more than ``tol`` m from the twin's."""
    n = min(ep.T, twin.T)
    d = np.linalg.norm(ep.world_positions[:n] - twin.world_positions[:n], axis=-1)  # (n, C)
    return {
        name: int(np.argmax(d[:, c] > tol))
        for c, name in enumerate(ep.entity_names)
        if (d[:, c] > tol).any()
    }


@pytest.mark.parametrize(
    ("task", "mode"), FAILURE_CASES, ids=[f"{t}-{m}" for t, m in FAILURE_CASES]
)
def test_affected_entities_are_the_first_to_depart(made, task, mode) -> None:
    # The ground truth agrees with the physics: the first object to move differently from
    # the nominal twin is an affected one, and every affected entity does move differently,
    # except that a skipped object only departs once the twin picks it, which can come after
    # the (shorter) injected recording has ended (conveyor_sorting seed 7: only the gripper
    # departs); these seeds have it.
    m = made[(task, mode)]
    dep = _departures(m.ep, m.twin)
    assert set(m.ep.affected) <= set(dep), dep
    objects = {n: t for n, t in dep.items() if n != "gripper"}
    first = min(objects.values())
    assert {n for n, t in objects.items() if t == first} <= set(m.ep.affected), dep


def test_failure_modes_name_their_entities() -> None:
    # every failure mode overrides ``affected``; one that does not refuses to guess
    class Silent(fi.BaseInjector):
        name = "silent"
        tasks = ("table_setting",)

    with pytest.raises(NotImplementedError, match="silent"):
        Silent("table_setting").affected({"obj": "fork"})
    for cls in fi.FAILURES.values():
        assert cls.affected is not fi.BaseInjector.affected, cls.name
    assert fi.make_injector("lighting", "table_setting").affected({}) == []
