"""Gymnasium environments, the scripted expert as a policy, wrappers and BC policies (issue #19)."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import sim_tasks  # noqa: E402
import sim_tasks.envs as E  # noqa: E402
from failure_injectors import make_episode  # noqa: E402
from failure_injectors.wrappers import InjectFailure  # noqa: E402
from sim_tasks import SimError  # noqa: E402
from watchdog.io.dataset import load_split  # noqa: E402

TASKS = tuple(E.ENV_IDS)


# ------------------------------------------------------------------ item 1: the environments
@pytest.mark.parametrize("task", TASKS)
def test_check_env_passes(task: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make(E.ENV_IDS[task], image_size=(48, 64), max_frames=12, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def _arm_pairs() -> list[tuple[str, str]]:
    """(task, embodiment) for every installed robot arm set up for the task."""
    from sim_tasks.embodiments import available_embodiments, get_embodiment

    pairs = []
    for emb in available_embodiments():
        for task in TASKS:
            tasks = get_embodiment(emb).tasks
            if emb != "gripper" and (not tasks or task in tasks):
                pairs.append((task, emb))
    return pairs


@pytest.mark.parametrize(("task", "embodiment"), _arm_pairs())
def test_check_env_passes_on_every_arm(task: str, embodiment: str) -> None:
    """gymnasium's checker on each robot arm (issue #19's done-when): the action stays the
    end-effector command the IK follows, proprio is the arm's joints, one track per end effector."""
    from gymnasium.utils.env_checker import check_env

    from sim_tasks.embodiments import get_embodiment

    env = gym.make(
        E.ENV_IDS[task], embodiment=embodiment, image_size=(48, 64), max_frames=8,
        render_mode="rgb_array",
    )  # fmt: skip
    check_env(env.unwrapped, skip_render_check=False)
    emb = get_embodiment(embodiment)
    obs, _ = env.reset(seed=0)
    assert obs["proprio"].shape == (len(emb.proprio_names),)
    n_obj = len(sim_tasks.SCENES[task].entity_names) - 1
    assert obs["tracks"].shape == (n_obj + len(emb.end_effectors), 2)
    env.close()


def _all_pairs() -> list[tuple[str, str]]:
    return [(t, "gripper") for t in TASKS] + _arm_pairs()


@pytest.mark.parametrize("mode", ["ee_delta", "joint"])
@pytest.mark.parametrize(("task", "embodiment"), _all_pairs())
def test_check_env_passes_in_every_action_mode(task: str, embodiment: str, mode: str) -> None:
    """gymnasium's checker in the other action modes, every task x robot ("ee" above); the joint
    box is the robot's own action layout, the one the Episode records."""
    from gymnasium.utils.env_checker import check_env

    from sim_tasks.embodiments import get_embodiment

    env = E.WatchdogEnv(task, embodiment=embodiment, image_size=(48, 64), max_frames=6,
                        action_mode=mode)  # fmt: skip
    check_env(env, skip_render_check=True)
    n = len(get_embodiment(embodiment).action_names) if mode == "joint" else 5
    assert env.action_space.shape == (n,)
    _, info = env.reset(seed=0)
    assert env.action_space.contains(info["expert_action"])  # the expert acts in the mode
    env.close()


@pytest.mark.parametrize(
    "embodiment", ["so101", "panda", pytest.param("aloha", marks=pytest.mark.slow)]
)
def test_joint_mode_expert_records_the_ee_mode_episode(embodiment: str) -> None:
    """Joint targets go to the actuators (no IK in the step) and the grasp rule reads the gripper
    joint's command: the expert's joint targets reproduce the "ee" episode bit for bit, both
    grasps included (the welds engage from the joint command). ALOHA: the schedule's hand-over
    to the other arm between the two objects must survive the joint step's arm choice."""
    from sim_tasks.embodiments import available_embodiments

    if embodiment not in available_embodiments():
        pytest.skip(f"{embodiment} assets not installed")
    task = "conveyor_sorting"
    ref = E.run_episode(E.WatchdogEnv(task, embodiment=embodiment), E.ExpertPolicy(), seed=1)
    env = E.WatchdogEnv(task, embodiment=embodiment, action_mode="joint")
    _, info = env.reset(seed=1)
    applied = []
    while True:
        applied.append(info["expert_action"])
        _, _, term, trunc, info = env.step(applied[-1])
        if term or trunc:
            break
    ep = env.episode
    assert ep.digest() == ref.digest() and ep.meta["success"]
    assert sorted(e["obj"] for e in ep.meta["events"] if e["event"] == "grasp") == [
        "can",
        "plastic",
    ]
    # what the Episode records as actions are the joint targets the policy sent, inside the box
    n = {"so101": 6, "panda": 8, "aloha": 14}[embodiment]
    assert ep.actions.shape[1] == env.action_space.shape[0] == n
    assert all(env.action_space.contains(a) for a in applied)
    assert any(np.array_equal(ep.actions[1], a) for a in applied[:4])


def test_so101_joint_mode_holds_through_a_table_setting() -> None:
    """On table setting the SO-101 holds its jaw at the angle it had at the weld, an opening of a
    plate's or glass's width: in joint mode that target is the hold command, not a release (read
    as an opening it dropped every object at the first step of its carry and regrasped it)."""
    from sim_tasks.embodiments import available_embodiments

    if "so101" not in available_embodiments():
        pytest.skip("so101 assets not installed")
    ref = E.run_episode(
        E.WatchdogEnv("table_setting", embodiment="so101"), E.ExpertPolicy(), seed=1
    )
    env = E.WatchdogEnv("table_setting", embodiment="so101", action_mode="joint")
    _, info = env.reset(seed=1)
    while True:
        _, _, term, trunc, info = env.step(info["expert_action"])
        if term or trunc:
            break
    ep = env.episode
    grasps = [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]
    assert sorted(grasps) == ["fork", "glass", "knife", "plate"]  # one grasp per object
    assert ep.meta["success"] and ep.digest() == ref.digest()


def test_joint_mode_bypasses_the_ik_and_releases_from_the_joint_command() -> None:
    """A joint target off the IK's solution is what the actuators get; opening the gripper joint
    while holding releases the weld, as an opening command does in "ee" mode."""
    env = E.WatchdogEnv("conveyor_sorting", embodiment="panda", action_mode="joint")
    _, info = env.reset(seed=1)
    hand = env.scene.gripper
    q = info["expert_action"] + np.r_[0.05, np.zeros(7)]  # joint 1 off the IK's target
    _, _, _, _, info = env.step(q)
    np.testing.assert_array_equal(hand.action(), q)  # ctrl = the command, not an IK solution
    while hand.holding is None:
        _, _, _, _, info = env.step(info["expert_action"])
    q = info["expert_action"].copy()
    assert q[7] > 0  # the Panda holds at the grip width, not closed: still a hold command
    _, _, _, _, info = env.step(q)
    assert hand.holding is not None
    q = info["expert_action"].copy()
    q[7] = env.action_space.high[7]  # fingers wide open
    env.step(q)
    assert hand.holding is None


@pytest.mark.parametrize("embodiment", ["gripper", "so101"])
def test_ee_delta_steps_the_target_and_the_expert_succeeds(embodiment: str) -> None:
    from sim_tasks.embodiments import available_embodiments
    from sim_tasks.envs.actions import DELTA_XYZ

    if embodiment not in available_embodiments():
        pytest.skip(f"{embodiment} assets not installed")
    env = E.WatchdogEnv("conveyor_sorting", embodiment=embodiment, action_mode="ee_delta")
    env.reset(seed=1)
    t0 = env.target.copy()
    env.step(np.array([0.005, -1.0, 0.0, 0.0, 0.05]))  # y clipped to the bound
    np.testing.assert_allclose(env.target, t0 + np.array([0.005, -DELTA_XYZ, 0, 0, 0.05 - t0[4]]))
    ep = E.run_episode(env, E.ExpertPolicy(), seed=1)
    assert ep.meta["success"]
    assert sorted(e["obj"] for e in ep.meta["events"] if e["event"] == "grasp") == [
        "can",
        "plastic",
    ]


def test_gripper_joint_mode_is_its_mocap_command() -> None:
    """The mocap gripper's actuated DOF are the 5 mocap ones: "joint" is the "ee" action."""
    a = E.WatchdogEnv("table_setting", max_frames=20)
    b = E.WatchdogEnv("table_setting", max_frames=20, action_mode="joint")
    assert b.action_space == a.action_space
    assert E.run_episode(a, E.ExpertPolicy(), seed=3).digest() == (
        E.run_episode(b, E.ExpertPolicy(), seed=3).digest()
    )
    with pytest.raises(SimError, match="action_mode 'torque'"):
        E.WatchdogEnv("table_setting", action_mode="torque")
    env = E.WatchdogEnv("conveyor_sorting", embodiment="panda", action_mode="joint")
    env.reset(seed=0)
    with pytest.raises(SimError, match="'joint' action must be 8 finite numbers"):
        env.step(np.zeros(5))


@pytest.mark.parametrize("task", TASKS)
def test_check_env_with_images_and_masks(task: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = E.WatchdogEnv(task, image_size=(32, 40), max_frames=6, images=True, perception="mask")
    check_env(env)
    obs, _ = env.reset(seed=1)
    assert obs["image"].shape == (32, 40, 3) and obs["image"].dtype == np.uint8
    assert obs["image"].any()


def test_render_rgb_array() -> None:
    env = E.WatchdogEnv("table_setting", image_size=(24, 32), render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img is not None and img.shape == (24, 32, 3) and img.dtype == np.uint8
    assert img.std() > 0  # not a blank frame
    assert E.WatchdogEnv("table_setting").render() is None  # no render_mode: nothing


def test_bad_keywords_name_the_problem() -> None:
    with pytest.raises(SimError, match="embodiment 'ur5'"):
        E.WatchdogEnv("table_setting", embodiment="ur5")
    with pytest.raises(SimError, match="unknown camera 'side'.*available: main"):
        E.WatchdogEnv("table_setting", camera="side")
    with pytest.raises(SimError, match="perception"):
        E.WatchdogEnv("table_setting", perception="lidar")
    env = E.WatchdogEnv("table_setting")
    with pytest.raises(SimError, match="reset"):
        env.step(np.zeros(5))
    env.reset(seed=0)
    with pytest.raises(SimError, match="5 finite numbers"):
        env.step(np.array([0.0, 0.0, np.nan, 0.0, 0.0]))


@pytest.mark.parametrize("task", TASKS)
def test_reset_draws_the_rollout_scene(task: str) -> None:
    env = E.WatchdogEnv(task)
    obs, info = env.reset(seed=11)
    ref = sim_tasks.rollout(sim_tasks.make_scene(task), 11, max_frames=1)
    assert np.array_equal(info["world_positions"], ref.world_positions[0])
    assert np.array_equal(obs["tracks"][obs["valid"] == 1], ref.positions[0][ref.valid[0]])
    assert np.array_equal(obs["proprio"], ref.proprio[0])
    assert env.unwrapped.sim.params == ref.meta["params"]
    assert info["recorded"] and info["frame"] == 0 and info["phase"]["name"] == "approach"


# ------------------------------------------------------------------ item 2: expert == rollout
@pytest.mark.parametrize("task", TASKS)
def test_expert_reproduces_rollout_bit_for_bit(task: str) -> None:
    env = gym.make(E.ENV_IDS[task])
    expert = E.ExpertPolicy()
    obs, info = env.reset(seed=5)
    phases, recorded, reward, term, trunc = set(), 1, 0.0, False, False
    while not (term or trunc):
        action = expert(obs, info)
        assert env.action_space.contains(action)
        obs, reward, term, trunc, info = env.step(action)
        phases.add(info["phase"]["name"])
        recorded += info["recorded"]
    ep = env.unwrapped.episode
    ref = sim_tasks.rollout(sim_tasks.make_scene(task), 5)
    assert ep.digest() == ref.digest()
    assert ep.meta["events"] == ref.meta["events"]
    assert term and not trunc and reward == 1.0 and info["success"]
    assert recorded == ep.T and info["frame"] == ep.T - 1
    assert {"carry", "release", "home", "done"} <= phases
    # the tracks of the last step are the episode's last frame
    assert np.array_equal(obs["tracks"][ep.valid[-1]], ep.positions[-1][ep.valid[-1]])


def test_a_different_action_changes_the_episode() -> None:
    """The env really is driven by the action: a perturbed expert records another episode."""
    env = E.WatchdogEnv("table_setting")
    expert = E.ExpertPolicy()

    def nudged(obs, info):
        a = expert(obs, info)
        a[0] += 0.02 if info["step"] > 30 else 0.0
        return a

    ep = E.run_episode(env, nudged, seed=5)
    ref = sim_tasks.rollout(sim_tasks.make_scene("table_setting"), 5)
    assert ep.digest() != ref.digest()
    assert np.array_equal(ep.actions[:2], ref.actions[:2])  # frames before step 31 agree
    assert not np.array_equal(ep.actions[10], ref.actions[10])


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    from failure_injectors.generate import generate_dataset

    out = tmp_path_factory.mktemp("gen") / "ds"
    with pytest.warns(UserWarning, match="n_calib"):
        generate_dataset(
            "table_setting",
            out,
            seed=3,
            n_train=2,
            n_calib=0,
            n_test_per_mode=1,
            failures=["drop", "misplacement", "order_violation"],
            benign=["lighting"],
        )
    return out


def test_expert_reproduces_generated_digests(generated) -> None:
    """Env + InjectFailure + ExpertPolicy gives every episode of ``watchdog generate`` exactly."""
    import json

    rows = json.loads((generated / "manifest.json").read_text())["episodes"]
    eps = {ep.episode_id: ep for s in ("train", "test") for ep in load_split(generated / f"{s}.h5")}
    assert len(rows) == 2 + 1 + 1 + 3
    for row in rows:
        gen_ep = eps[row["episode_id"]]
        attempt = gen_ep.meta["generation"]["attempt"]
        env = InjectFailure(
            E.WatchdogEnv("table_setting"), row["failure"], benign=row["benign"], attempt=attempt
        )
        ep = E.run_episode(env, E.ExpertPolicy(), seed=row["seed"])
        assert ep.digest() == row["sha256"], row["episode_id"]
        assert ep.onset_step == row["onset_step"] and ep.failure == row["failure"]
        assert ep.meta["outcome"] == gen_ep.meta["outcome"]
        assert ep.meta["injection"] == gen_ep.meta["injection"]


# ------------------------------------------------------------------ item 3: wrappers
@pytest.mark.parametrize(
    ("task", "mode"), [("table_setting", "drop"), ("conveyor_sorting", "wrong_bin")]
)
def test_inject_failure_labels_online_as_make_episode(task: str, mode: str) -> None:
    seed = 4
    ref = make_episode(task, seed, mode)
    env = InjectFailure(E.WatchdogEnv(task), mode)
    expert = E.ExpertPolicy()
    obs, info = env.reset(seed=seed)
    labels = [info["label"]]
    while True:
        obs, _, term, trunc, info = env.step(expert(obs, info))
        if info["recorded"]:
            labels.append(info["label"])
        if term or trunc:
            break
    ep = env.unwrapped.episode
    assert ep.digest() == ref.digest()
    assert info["onset_step"] == ref.onset_step and info["failure"] == mode
    assert labels == ref.labels.tolist()  # the causal labels equal the offline ones
    assert not ep.meta["outcome"]["task_success"]


SIZE = (96, 128)


@pytest.fixture(scope="module")
def watch_model():
    """TPC-time fitted on a few nominal table-setting rollouts at a small image size."""
    from watchdog.calibration.conformal import ConformalCalibrator
    from watchdog.detectors.registry import make_detector

    train = [make_episode("table_setting", s, image_size=SIZE) for s in (20, 21, 22, 25, 26)]
    det = make_detector("tpc-time").fit(train)
    calib = [make_episode("table_setting", s, image_size=SIZE) for s in (23, 24)]
    cal = ConformalCalibrator(0.5).fit([det.score(ep) for ep in calib], fps=train[0].fps)
    return det, cal, train


def _run(env, seed, policy=None):
    policy = E.ExpertPolicy() if policy is None else policy
    obs, info = env.reset(seed=seed)
    infos = [info]
    while True:
        obs, _, term, trunc, info = env.step(policy(obs, info))
        infos.append(info)
        if term or trunc:
            return env.unwrapped.episode, infos, term, trunc


def test_watchdog_wrapper_equals_the_online_monitor_and_safe_stops(watch_model) -> None:
    from watchdog.online.monitor import OnlineMonitor

    det, cal, _ = watch_model
    full = make_episode("table_setting", 4, "drop", image_size=SIZE)
    scores = det.score(full)
    cal.threshold_ = float(scores[: full.onset_step].max())  # alarms only after the onset
    offline = OnlineMonitor(det, cal).run(full, stop_at_alarm=True)
    assert offline.first_alarm is not None

    env = E.Watchdog(
        InjectFailure(E.WatchdogEnv("table_setting", image_size=SIZE), "drop"), det, cal
    )
    ep, infos, term, trunc = _run(env, 4)
    frames = [i["watchdog"] for i in infos if i["recorded"]]
    assert [f["score"] for f in frames] == offline.scores  # stream == offline monitor
    assert [f["alarm"] for f in frames] == offline.alarms
    assert trunc and not term and ep.T == offline.first_alarm + 1  # safe stop at the alarm
    assert ep.meta["stopped_at_frame"] == offline.first_alarm
    last = infos[-1]["watchdog"]
    assert last["alarm"] and last["alarm_entities"] == offline.alarm_entities
    assert last["entity_scores"].shape == (len(ep.entity_names),)
    assert np.array_equal(ep.positions, full.positions[: ep.T])  # a prefix of the full run
    assert ep.onset_step == full.onset_step and ep.labels.sum() == ep.T - full.onset_step

    env = E.Watchdog(E.WatchdogEnv("table_setting", image_size=SIZE), det, cal, stop_on_alarm=False)
    ep2, infos2, term2, _ = _run(env, 4)
    assert term2 and ep2.T == make_episode("table_setting", 4, image_size=SIZE).T
    assert all("watchdog" in i for i in infos2)


@pytest.mark.parametrize("fmt", ["native", "lerobot"])
def test_record_episodes_writes_what_ran(tmp_path, fmt: str) -> None:
    from watchdog.formats import read_dataset

    out = tmp_path / "rec"
    env = E.RecordEpisodes(InjectFailure(E.WatchdogEnv("conveyor_sorting"), "drop"), out, fmt)
    ran = [E.run_episode(env, E.ExpertPolicy(), seed=s) for s in (1, 2)]
    env.close()
    got = read_dataset(out, "train", fmt=fmt)
    assert len(got) == 2
    assert [ep.onset_step for ep in got] == [ep.onset_step for ep in ran]
    for a, b in zip(got, ran, strict=True):
        np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-5)
        assert np.array_equal(a.labels, b.labels)
    if fmt == "native":
        assert [ep.digest() for ep in got] == [ep.digest() for ep in ran]


# ------------------------------------------------------------------ item 4: BC policies
@pytest.fixture(scope="module")
def demos():
    return [
        sim_tasks.rollout(sim_tasks.make_scene("conveyor_sorting"), s, image_size=SIZE)
        for s in (1, 2)
    ]


@pytest.mark.parametrize("kind", ["mlp", "flow"])
def test_policy_training_is_deterministic_and_round_trips(tmp_path, demos, kind: str) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("safetensors")
    from sim_tasks.policies import (
        BCPolicy,
        PolicyConfig,
        evaluate_policy,
        frame_features,
        train_policy,
    )

    def fit(seed: int) -> BCPolicy:
        cfg = PolicyConfig("conveyor_sorting", kind=kind, steps=40, hidden=32, batch=64, seed=seed)
        return train_policy(demos, cfg)

    a, b, c = fit(0), fit(0), fit(1)
    wa, wb, wc = (
        np.concatenate([v.numpy().ravel() for v in p.net.state_dict().values()]) for p in (a, b, c)
    )
    assert np.array_equal(wa, wb) and not np.array_equal(wa, wc)
    assert a.config.image_size == SIZE and a.config.fps == demos[0].fps
    a.save(tmp_path / "p")
    assert not list((tmp_path / "p").glob("*.pkl"))
    back = BCPolicy.load(tmp_path / "p")
    ep = demos[0]
    f = frame_features(ep.positions[5], ep.valid[5], ep.proprio[5], 5 / ep.fps, ep.image_size)
    a.reset(3)
    back.reset(3)
    assert np.array_equal(a.predict_chunk(f), back.predict_chunk(f))
    assert a.predict_chunk(f).shape == (4, 5)
    # in the loop: same seeds -> the same rollouts
    r1 = evaluate_policy(back, "conveyor_sorting", [7], image_size=SIZE, fps=ep.fps)
    r2 = evaluate_policy(
        BCPolicy.load(tmp_path / "p"), "conveyor_sorting", [7], image_size=SIZE, fps=ep.fps
    )
    assert r1["results"] == r2["results"] and 0.0 <= r1["success_rate"] <= 1.0


def test_policy_features_match_what_the_env_observes(demos) -> None:
    """Training features of frame t == features the policy builds from the env at frame t."""
    from sim_tasks.policies import frame_features

    ep = demos[0]
    env = E.WatchdogEnv("conveyor_sorting", image_size=SIZE)
    obs, info = env.reset(seed=1)
    expert, got = E.ExpertPolicy(), []
    while len(got) < 8:
        if info["recorded"]:
            got.append(
                frame_features(
                    obs["tracks"], obs["valid"], obs["proprio"], info["frame"] / env.fps, SIZE
                )
            )
        obs, _, _, _, info = env.step(expert(obs, info))
    want = frame_features(
        ep.positions[:8], ep.valid[:8], ep.proprio[:8], np.arange(8) / ep.fps, SIZE
    )
    np.testing.assert_array_equal(np.stack(got), want)


def test_policy_cli_train_and_eval(tmp_path, capsys) -> None:
    pytest.importorskip("torch")
    import json

    from watchdog.cli import main
    from watchdog.io.dataset import write_split

    data = tmp_path / "demos"
    write_split(
        data / "train.h5",
        [sim_tasks.rollout(sim_tasks.make_scene("conveyor_sorting"), 3, image_size=SIZE)],
    )
    assert (
        main(
            [
                "policy",
                "train",
                "--task",
                "conveyor_sorting",
                "--data",
                str(data),
                "--out",
                str(tmp_path / "p"),
                "--steps",
                "5",
                "--hidden",
                "16",
            ]
        )
        == 0
    )
    rec = json.loads(capsys.readouterr().out)
    assert rec["demos"] == 1 and rec["samples"] > 100
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "policy",
                "eval",
                "--policy",
                str(tmp_path / "p"),
                "--episodes",
                "1",
                "--expert",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert res["episodes"] == 1 and res["expert_success_rate"] == 1.0
    r0 = res["results"][0]
    assert sum(res["natural_failures"].values()) == 1
    assert (r0["natural_failure"] == "nominal") == r0["success"]
    assert r0["natural_failure"] in (*E.NATURAL_MODES, "nominal")
    nat = tmp_path / "natural"
    argv = [
        "policy",
        "generate",
        "--policy",
        str(tmp_path / "p"),
        "--out",
        str(nat),
        "--episodes",
        "2",
    ]
    assert main(argv) == 0
    man = json.loads((nat / "manifest.json").read_text())
    eps = load_split(nat / "test.h5")
    assert sum(man["modes"].values()) == len(eps) == len(man["episodes"]) == 2
    for row, ep in zip(man["episodes"], eps, strict=True):
        assert row["sha256"] == ep.digest() and row["mode"] == ep.failure
        assert row["onset_step"] == ep.onset_step
        if ep.onset_step is not None:
            assert ep.labels.tolist() == [int(t >= ep.onset_step) for t in range(ep.T)]
    assert main(argv) == 1  # exists: refused without --overwrite
    capsys.readouterr()
    assert main(["policy", "eval", "--policy", str(tmp_path / "nope")]) == 1
    assert "cannot read the policy" in capsys.readouterr().err
    assert (
        main(
            [
                "policy",
                "train",
                "--task",
                "kitchen",
                "--data",
                str(data),
                "--out",
                str(tmp_path / "q"),
            ]
        )
        == 1
    )


def test_learned_policy_runs_under_the_watchdog(watch_model) -> None:
    """A trained BC policy in the loop with the Watchdog wrapper: every frame is scored."""
    pytest.importorskip("torch")
    from sim_tasks.policies import PolicyConfig, train_policy

    det, cal, train = watch_model
    policy = train_policy(train, PolicyConfig("table_setting", steps=5, hidden=16))
    env = E.Watchdog(
        E.WatchdogEnv("table_setting", image_size=SIZE, max_frames=30), det, cal, False
    )
    policy.reset(0)
    ep, infos, _, _ = _run(env, 9, policy)
    scores = [i["watchdog"]["score"] for i in infos if i["recorded"]]
    assert len(scores) == ep.T == 30 and np.isfinite(scores).all()
    np.testing.assert_allclose(scores, det.score(ep), rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------ item 5: natural-failure rules
NATURAL_OF = {
    ("table_setting", None): "nominal",
    ("table_setting", "drop"): "grasp_lost",
    ("table_setting", "misplacement"): "misplaced",
    ("table_setting", "swap"): "misplaced",
    ("table_setting", "order_violation"): "order_broken",
    ("table_setting", "missed_object"): "not_picked",
    ("conveyor_sorting", None): "nominal",
    ("conveyor_sorting", "drop"): "grasp_lost",
    ("conveyor_sorting", "misplacement"): "grasp_lost",
    ("conveyor_sorting", "swap"): "wrong_bin",
    ("conveyor_sorting", "wrong_bin"): "wrong_bin",
    ("conveyor_sorting", "missed_object"): "not_picked",
}


def _plan(task: str, seed: int):
    """The nominal plan of the scene ``rollout(scene, seed)`` draws."""
    from failure_injectors import get_scene

    scene = get_scene(task)
    scene.reset(sim_tasks.scene_rng(seed))
    return scene.make_plan()


@pytest.mark.parametrize(("task", "mode"), list(NATURAL_OF))
def test_natural_rules_recover_the_injected_modes(task: str, mode: str | None) -> None:
    ep = make_episode(task, 2, mode)
    got = E.natural_failure(ep, _plan(task, 2), ep.meta["outcome"])
    assert got["mode"] == NATURAL_OF[(task, mode)]
    if mode is None:
        assert got["onset_step"] is None and not got["events"]
    else:
        assert ep.onset_step <= got["onset_step"] < ep.T
        if mode == "drop":  # the weld lets go at the injected frame itself
            assert got["onset_step"] == ep.onset_step


def test_natural_rules_timeout_and_unexplained() -> None:
    ep = sim_tasks.rollout(sim_tasks.make_scene("table_setting"), 2, max_frames=40)
    plan = _plan("table_setting", 2)
    got = E.natural_failure(ep, plan, {"task_success": False})
    assert got["mode"] == "not_picked"  # nothing after the plate was picked in 40 frames
    grasped = [{"event": "grasp", "obj": o, "frame": 1} for o in plan.objects]  # all picked
    timed_out = ep.replace(meta={**ep.meta, "events": grasped})
    h = ep.proprio[:, 5]
    assert ep.meta["truncated"] and not (h[:-1] > h[1:]).any()  # no release in 40 frames
    assert E.natural_failure(timed_out, plan, {"task_success": False})["mode"] == "timeout"
    assert E.natural_failure(timed_out, plan, {"task_success": True})["mode"] == "nominal"
    settled = ep.replace(meta={**ep.meta, "events": grasped, "truncated": False})
    got = E.natural_failure(settled, plan, {"task_success": False})
    assert got == {
        "mode": "unexplained",
        "onset_step": ep.T - 1,
        "events": [{"rule": "unexplained", "obj": None, "frame": ep.T - 1}],
    }


def test_camera_picks_the_view_of_tracks_and_render() -> None:
    """``camera=`` is the tracking view (issue 18 item 4): the same state seen from ``front``
    gives other pixel tracks and another rendered image than from ``main``."""
    obs, frames = {}, {}
    for cam in ("main", "front"):
        env = E.WatchdogEnv("table_setting", camera=cam, render_mode="rgb_array")
        o, _ = env.reset(seed=3)
        obs[cam], frames[cam] = o, env.render()
        assert env.observation_space.contains(o)
        env.close()
    assert obs["main"]["valid"].any() and obs["front"]["valid"].any()
    assert not np.allclose(obs["main"]["tracks"], obs["front"]["tracks"])
    assert frames["main"].shape == frames["front"].shape
    assert not np.array_equal(frames["main"], frames["front"])
