"""Failure localisation (issue #22): top-1 / top-2 accuracy, ties, confusion, plot, truth.

Hand-computed cases, hypothesis properties on synthetic traces, a cross-check against
scikit-learn, and an end-to-end run on simulated episodes whose attribution is the oracle
departure from the nominal twin.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import confusion_matrix, top_k_accuracy_score

from watchdog.core.episode import NOMINAL, Episode
from watchdog.core.errors import ConfigError, EpisodeError, WatchdogError
from watchdog.evaluation.localisation import (
    first_alarm,
    localisation_metrics,
    localise,
    plot_confusion,
    rank_entities,
)
from watchdog.formats import read_splits, write_dataset

T = 8
ONSET = 3


def _ep(
    names: tuple[str, ...],
    failure: str = NOMINAL,
    affected: tuple[str, ...] | None = (),
    onset: int | None = ONSET,
    task: str = "toy",
    eid: str = "e",
) -> Episode:
    """A tiny episode; ``affected=None`` leaves the injection record out (a foreign one)."""
    C = len(names)
    if failure == NOMINAL:
        onset = None
    meta = {} if affected is None or onset is None else {"injection": {"affected": list(affected)}}
    return Episode(
        task=task,
        entity_names=names,
        entity_classes=np.arange(C),
        positions=np.zeros((T, C, 2)),
        valid=np.ones((T, C), bool),
        labels=(np.arange(T) >= (onset if onset is not None else T)).astype(np.int8),
        image_size=(16, 16),
        fps=10.0,
        failure=failure,
        onset_step=onset,
        episode_id=eid,
        meta=meta,
    )


def _trace(C: int, row, at: int) -> np.ndarray:
    s = np.zeros((T, C))  # (T, C)
    s[at] = row
    return s


NAMES = ("a", "b", "g")


# ------------------------------------------------------------------ hand-computed
def test_hand_computed_case() -> None:
    eps = [
        _ep(NAMES, "drop", ("a",), eid="1"),  # top a: top1 hit, top2 hit
        _ep(NAMES, "swap", ("a", "b"), eid="2"),  # top a, g: top1 hit, top2 (both) miss
        _ep(NAMES, "drop", ("b",), eid="3"),  # a ties b: the tie goes against b -> top1 miss
        _ep(NAMES, "drop", ("a",), eid="4"),  # early alarm: excluded
        _ep(NAMES, "swap", ("a", "b"), eid="5"),  # missed: excluded
        _ep(NAMES, eid="6"),  # nominal: ignored
        _ep(NAMES, "drop", None, eid="7"),  # no recorded truth: skipped and counted
    ]
    rows = [(0.9, 0.1, 0.5), (0.9, 0.1, 0.5), (1.0, 1.0, 0.0)]
    traces = [_trace(3, r, 4) for r in rows] + [np.full((T, 3), np.nan)] * 2 + [None] * 2
    alarms = [4, 4, 4, ONSET - 1, None, 2, 5]
    out = localisation_metrics(eps, traces, alarms)
    ov = out["overall"]
    assert ov["n"] == 3 and ov["n_failure"] == 6
    assert (ov["n_early"], ov["n_missed"], ov["n_no_affected"]) == (1, 1, 1)
    assert ov["top1"] == pytest.approx(2 / 3) and ov["top2"] == pytest.approx(2 / 3)
    assert ov["localised"] == pytest.approx(1 / 3) and ov["k"] is None
    drop, swap = out["per_failure"]["drop"], out["per_failure"]["swap"]
    assert (drop["n"], drop["top1"], drop["top2"], drop["localised"], drop["k"]) == (
        2,
        0.5,
        1,
        0.5,
        1,
    )
    assert (drop["n_failure"], drop["n_early"], drop["n_no_affected"]) == (4, 1, 1)
    assert (swap["n"], swap["top1"], swap["top2"], swap["localised"], swap["k"]) == (1, 1, 0, 0, 2)
    assert swap["n_missed"] == 1
    conf = out["confusion"]["toy"]
    assert conf["entities"] == ["a", "b", "g"] and conf["n"] == 3
    assert conf["matrix"] == [[2.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    json.dumps(out)  # ready for evaluate --json


def test_swap_miss_splits_over_both_rows_and_exclude() -> None:
    ep = _ep(NAMES, "swap", ("a", "b"))
    out = localisation_metrics([ep], [_trace(3, (0.0, 0.1, 0.9), 5)], [5])
    assert out["confusion"]["toy"]["matrix"] == [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]
    # without the gripper in the ranking, a and b are the top two
    out = localisation_metrics([ep], [_trace(3, (0.0, 0.1, 0.9), 5)], [5], exclude=("g",))
    assert out["overall"]["top2"] == 1.0 and out["overall"]["top1"] == 1.0
    assert out["confusion"]["toy"]["entities"] == ["a", "b"]
    assert out["confusion"]["toy"]["matrix"] == [[0, 0], [0, 1]]  # b ranked first: (b, b)


def test_rank_entities_ties_and_errors() -> None:
    assert rank_entities(np.array([1.0, 2.0, 2.0]), NAMES) == [("b", 2.0), ("g", 2.0), ("a", 1.0)]
    got = rank_entities(np.array([1.0, 2.0, 2.0]), NAMES, tie_last=("b",))
    assert [n for n, _ in got] == ["g", "b", "a"]
    got = rank_entities(np.array([-np.inf, 0.0, np.inf]), NAMES, exclude=("a",))
    assert [n for n, _ in got] == ["g", "b"]
    with pytest.raises(ConfigError, match=r"NaN for \['b'\]"):
        rank_entities(np.array([1.0, np.nan, 0.0]), NAMES)
    with pytest.raises(ConfigError, match="expected 3 values"):
        rank_entities(np.zeros(2), NAMES)


def test_bad_inputs_are_one_line() -> None:
    ep = _ep(NAMES, "drop", ("a",), eid="x")
    cases = [
        (lambda: localise(ep, np.zeros((T, 2)), 4), EpisodeError, "shape"),
        (lambda: localise(ep, np.zeros((T, 3)), T), EpisodeError, "outside"),
        (lambda: localise(ep, np.full((T, 3), np.nan), 4), EpisodeError, "NaN"),
        (lambda: localise(ep, np.zeros((T, 3)), 4, exclude=("a",)), EpisodeError, "affected"),
        (lambda: localise(_ep(NAMES, "drop", ("z",)), np.zeros((T, 3)), 4), EpisodeError, "'z'"),
        (lambda: localisation_metrics([ep], [None], [4]), EpisodeError, "no entity scores"),
        (lambda: localisation_metrics([ep], [], [4]), ConfigError, "one of each"),
        (lambda: plot_confusion({}, "x.png"), ConfigError, "no scored"),
    ]
    for call, err, needle in cases:
        with pytest.raises(err, match=needle) as info:
            call()
        assert isinstance(info.value, WatchdogError) and "\n" not in str(info.value)


def test_first_alarm_and_empty_rates() -> None:
    assert first_alarm(np.array([0, 0, 1, 1], bool)) == 2
    assert first_alarm(np.zeros(4, bool)) is None
    out = localisation_metrics([_ep(NAMES)], [None], [None])
    assert out["overall"]["n"] == 0 and np.isnan(out["overall"]["top1"])
    assert out["per_failure"] == {} and out["confusion"] == {}


def test_plot_confusion_writes_a_png(tmp_path) -> None:
    eps = [_ep(NAMES, "drop", ("a",), task="t1"), _ep(("p", "q"), "drop", ("q",), task="t2")]
    traces = [_trace(3, (0.0, 1.0, 0.0), 4), _trace(2, (0.0, 1.0), 4)]
    conf = localisation_metrics(eps, traces, [4, 4])["confusion"]
    assert list(conf) == ["t1", "t2"]
    path = plot_confusion(conf, tmp_path / "sub" / "conf.png", title="tpc")
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert img.shape[1] > img.shape[0] > 100  # two panels side by side
    assert not list(path.parent.glob(".*tmp*"))


# ------------------------------------------------------------------ properties
@st.composite
def _cases(draw, distinct: bool = True):
    """Failure episodes over C entities with one or two affected, their alarm-step rows."""
    C = draw(st.integers(3, 6))
    names = tuple(f"e{i}" for i in range(C))
    n = draw(st.integers(1, 8))
    eps, rows = [], []
    for i in range(n):
        k = draw(st.integers(1, 2))
        aff = tuple(draw(st.permutations(names))[:k])
        eps.append(_ep(names, "swap" if k == 2 else "drop", aff, eid=str(i)))
        if distinct:
            rows.append(np.array(draw(st.permutations(range(C))), dtype=float))
        else:
            rows.append(np.array(draw(st.lists(st.integers(0, 2), min_size=C, max_size=C)), float))
    return names, eps, rows


def _run(eps, rows, **kw):
    return localisation_metrics(eps, [_trace(len(r), r, 5) for r in rows], [5] * len(eps), **kw)


@settings(max_examples=60, deadline=None)
@given(_cases(), st.randoms(use_true_random=False))
def test_permuting_entities_permutes_the_confusion(case, rnd) -> None:
    names, eps, rows = case
    perm = list(range(len(names)))
    rnd.shuffle(perm)  # new order: entity perm[j] at position j
    eps2 = [ep.replace(entity_names=tuple(names[p] for p in perm)) for ep in eps]
    rows2 = [r[perm] for r in rows]
    a, b = _run(eps, rows), _run(eps2, rows2)
    for key in ("top1", "top2", "localised", "n"):
        assert a["overall"][key] == b["overall"][key]
    ma = np.array(a["confusion"]["toy"]["matrix"])
    mb = np.array(b["confusion"]["toy"]["matrix"])
    assert b["confusion"]["toy"]["entities"] == [names[p] for p in perm]
    np.testing.assert_array_equal(mb, ma[np.ix_(perm, perm)])
    assert np.trace(ma) == pytest.approx(a["overall"]["top1"] * len(eps))
    assert ma.sum() == pytest.approx(len(eps))


@settings(max_examples=60, deadline=None)
@given(_cases(distinct=False))
def test_top1_top2_order_and_ties(case) -> None:
    _, eps, rows = case
    out = _run(eps, rows)
    for ep, r in zip(eps, rows, strict=True):
        res = localise(ep, _trace(len(r), r, 5), 5)
        if len(ep.affected) == 1:  # one affected: top-1 hit implies top-2 hit
            assert res.hit(2) or not res.hit(1)
        else:  # both in the top two: the top one is affected
            assert res.hit(1) or not res.hit(2)
        assert res.localised == res.hit(len(ep.affected))
        # a tie never earns a hit: a hit needs a strict margin over every other entity
        idx = [ep.entity_names.index(a) for a in ep.affected]
        others = np.delete(r, idx)
        if res.hit(1):
            assert max(r[idx]) > others.max()
        if res.hit(2) and len(idx) == 2:
            assert min(r[idx]) > others.max()
    drop = out["per_failure"].get("drop")
    if drop:
        assert drop["top1"] <= drop["top2"]
    swap = out["per_failure"].get("swap")
    if swap:
        assert swap["top2"] <= swap["top1"]


@settings(max_examples=40, deadline=None)
@given(_cases(distinct=False), st.floats(0.0, 5.0))
def test_oracle_and_constant_attribution(case, level) -> None:
    _, eps, rows = case
    oracle = []
    for ep, r in zip(eps, rows, strict=True):
        o = r / 10.0  # (C,) noise in [0, 0.2]
        o[[ep.entity_names.index(a) for a in ep.affected]] += 1.0
        oracle.append(o)
    ov = _run(eps, oracle)["overall"]
    assert ov["top1"] == ov["top2"] == ov["localised"] == 1.0
    flat = _run(eps, [np.full_like(r, level) for r in rows])["overall"]
    assert flat["top1"] == flat["localised"] == 0.0  # an uninformative ranking localises nothing


@settings(max_examples=40, deadline=None)
@given(_cases(), st.lists(st.sampled_from(["early", "missed", "nominal"]), max_size=5))
def test_undetected_episodes_are_excluded(case, extra) -> None:
    names, eps, rows = case
    base = _run(eps, rows)
    more_eps, traces, alarms = list(eps), [_trace(len(r), r, 5) for r in rows], [5] * len(eps)
    for i, kind in enumerate(extra):
        more_eps.append(
            _ep(names, NOMINAL if kind == "nominal" else "drop", names[:1], eid=f"x{i}")
        )
        traces.append(np.full((T, len(names)), np.nan))  # never read
        alarms.append({"early": ONSET - 1, "missed": None, "nominal": 1}[kind])
    out = localisation_metrics(more_eps, traces, alarms)
    for key in ("n", "top1", "top2", "localised"):
        assert out["overall"][key] == base["overall"][key]
    assert out["confusion"] == base["confusion"]
    assert out["overall"]["n_early"] == extra.count("early")
    assert out["overall"]["n_missed"] == extra.count("missed")


@settings(max_examples=40, deadline=None)
@given(_cases())
def test_agrees_with_scikit_learn_for_one_affected_entity(case) -> None:
    names, eps, rows = case
    one = [(ep, r) for ep, r in zip(eps, rows, strict=True) if len(ep.affected) == 1]
    if not one:
        return
    out = _run([e for e, _ in one], [r for _, r in one])
    y = [names.index(ep.affected[0]) for ep, _ in one]
    score = np.stack([r for _, r in one])  # (n, C), distinct within a row
    labels = list(range(len(names)))
    for k in (1, 2):
        want = top_k_accuracy_score(y, score, k=k, labels=labels)
        assert out["overall"][f"top{k}"] == pytest.approx(want)
    want_m = confusion_matrix(y, score.argmax(1), labels=labels)
    np.testing.assert_array_equal(out["confusion"]["toy"]["matrix"], want_m)


# ------------------------------------------------------------------ formats
def test_foreign_episodes_have_no_affected_entities(tmp_path) -> None:
    # our own files keep the injection record (meta round-trips); a foreign file has none
    eps = [_ep(NAMES, "drop", ("b",), eid=f"d{i}") for i in range(2)]
    nom = [_ep(NAMES, eid=f"n{i}") for i in range(3)]
    write_dataset(
        {"train": nom[:2], "calib": nom[2:], "test": eps}, tmp_path / "rm.hdf5", "robomimic"
    )
    back = read_splits(tmp_path / "rm.hdf5")["test"]
    assert [e.affected for e in back] == [("b",), ("b",)]
    f = tmp_path / "foreign.hdf5"
    with h5py.File(f, "w") as h:
        data = h.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "env_kwargs": {}})
        data.attrs["entity_names"] = json.dumps(["cube", "eef"])
        for i in range(2):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = T
            g.attrs["success"] = bool(i)  # demo_0 failed (onset 0)
            g["actions"] = np.zeros((T, 7))
            g["obs/tracks"] = np.ones((T, 4))
            g["obs/agentview_image"] = np.zeros((T, 16, 20, 3), np.uint8)
    got = [e for v in read_splits(f).values() for e in v]
    failed = [e for e in got if e.is_failure]
    assert len(failed) == 1 and "injection" not in failed[0].meta
    assert failed[0].affected == () and failed[0].summary()["affected"] == []
    out = localisation_metrics(got, [None] * len(got), [0] * len(got))
    assert out["overall"]["n_no_affected"] == 1 and out["overall"]["n"] == 0


# ------------------------------------------------------------------ simulated episodes
SIM = [
    *[
        ("conveyor_sorting", m)
        for m in ("misplacement", "swap", "drop", "missed_object", "wrong_bin")
    ],
    ("table_setting", "drop"),
    ("table_setting", "order_violation"),
]


def test_oracle_departure_localises_simulated_failures() -> None:
    # End to end on real injected episodes: attribution = each entity's distance from its
    # nominal twin at that step (causal), alarm = the first step an object departs by 1 mm.
    # The metric then finds the affected entity on top in every episode.
    fi = pytest.importorskip("failure_injectors")
    from failure_injectors.generate import GenConfig, Job, run_job

    eps, traces, alarms = [], [], []
    for task, mode in SIM:
        ep = run_job(Job("test", 0, mode, 0, mode, ()), GenConfig(task, 5, "projection", False))[
            "episode"
        ]
        twin = fi.make_episode(task, ep.seed)
        n = min(ep.T, twin.T)
        d = np.zeros((ep.T, ep.C))  # (T, C)
        d[:n] = np.linalg.norm(ep.world_positions[:n] - twin.world_positions[:n], axis=-1)
        objects = [c for c, name in enumerate(ep.entity_names) if name != "gripper"]
        moved = (d[:, objects] > 1e-3).any(1)  # (T,)
        assert moved.any(), f"{task} {mode}: no object departs from the twin"
        alarm = int(np.argmax(moved))
        assert alarm >= ep.onset_step
        eps.append(ep)
        traces.append(d)
        alarms.append(alarm)
    out = localisation_metrics(eps, traces, alarms, exclude=("gripper",))
    assert out["overall"]["n"] == len(SIM) and out["overall"]["top1"] == 1.0
    assert set(out["per_failure"]) == {m for _, m in SIM}
    assert set(out["confusion"]) == {"conveyor_sorting", "table_setting"}
    conf = out["confusion"]["conveyor_sorting"]
    assert conf["entities"] == ["plastic", "can"] and np.trace(conf["matrix"]) == 5


# ------------------------------------------------------------------ wiring (evaluate, benchmark)
@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    """A small generated conveyor dataset: 8 nominal train, 4 calib, 2 drops, 2 misplacements."""
    pytest.importorskip("failure_injectors")
    import warnings

    from failure_injectors.generate import generate_dataset

    d = tmp_path_factory.mktemp("loc") / "data"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # n_calib=4 is below the recommended size
        generate_dataset(
            "conveyor_sorting",
            d,
            seed=5,
            n_train=8,
            n_calib=4,
            n_test_per_mode=2,
            failures=["drop", "misplacement"],
            benign=[],
            image_size=(96, 128),
        )
    return d


def _splits(d):
    from watchdog.formats import load_episodes

    return [load_episodes(d, s) for s in ("train", "calib", "test")]


def test_tpc_localises_simulated_drops_and_misplacements(sim_dir) -> None:
    """TPC (scene frame) fitted on 8 generated nominal episodes names the dropped / misplaced
    object at its first calibrated alarm in every detected episode; the gripper, which often
    scores highest (it carries the object), is never ranked."""
    from watchdog.detectors.registry import make_detector
    from watchdog.evaluation.pipeline import calibrate, evaluate

    train, calib, test = _splits(sim_dir)
    det = make_detector("tpc", preset="scene").fit(train)
    cal = calibrate(det, calib, 0.2)
    rec, scores = evaluate(det, cal, test)
    loc = rec["localisation"]
    assert loc["exclude"] == ["gripper"]
    for mode in ("drop", "misplacement"):
        block = loc["per_failure"][mode]
        assert block["n"] == 2 and block["top1"] == 1.0 and block["localised"] == 1.0
        assert rec["per_failure"][mode]["localisation"] == block  # mirrored for the tables
    conf = loc["confusion"]["conveyor_sorting"]
    assert conf["entities"] == ["plastic", "can"] and np.trace(conf["matrix"]) == 4
    # the ranking is the one at the calibrator's first alarm (cross-check by hand)
    for ep, s in zip(test, scores, strict=True):
        a = cal.first_alarm(s, fps=ep.fps)
        if ep.is_failure and a is not None and a >= ep.onset_step:
            row = det.entity_scores(ep)[a]
            assert ep.entity_names[int(np.argmax(row[:2]))] in ep.affected


def test_evaluate_json_carries_localisation(sim_dir, tmp_path, capsys) -> None:
    from watchdog.cli import main

    m = tmp_path / "m"
    assert (
        main(
            [
                "fit",
                "--detector",
                "tpc",
                "--preset",
                "scene",
                "--data",
                str(sim_dir),
                "--out",
                str(m),
            ]
        )
        == 0
    )
    assert main(["calibrate", "--model", str(m), "--data", str(sim_dir), "--alpha", "0.2"]) == 0
    out = tmp_path / "r.json"
    assert main(["evaluate", "--model", str(m), "--data", str(sim_dir), "--json", str(out)]) == 0
    text = out.read_text()
    assert "NaN" not in text  # strict JSON: an empty rate is null
    loc = json.loads(text)["localisation"]
    assert set(loc) >= {"overall", "per_failure", "confusion", "exclude"}
    assert loc["overall"]["n"] == 4 and loc["overall"]["top1"] == 1.0
    assert "loc. top-1" in capsys.readouterr().out  # the printed tables carry the columns


def test_non_attributing_detector_has_no_localisation(sim_dir) -> None:
    from conftest import StepwiseNearestDetector

    from watchdog.evaluation.pipeline import calibrate, evaluate
    from watchdog.evaluation.tables import overall_table, per_mode_table

    train, calib, test = _splits(sim_dir)
    det = StepwiseNearestDetector().fit(train)
    rec, _ = evaluate(det, calibrate(det, calib, 0.2), test)
    assert rec["localisation"] is None
    assert all(b["localisation"] is None for b in rec["per_failure"].values())
    row = overall_table([rec]).splitlines()[-1]
    assert row.rstrip(" |").endswith("– | – | – | –")  # the four localisation columns
    assert "drop / test-stepwise" in per_mode_table([rec])


def test_benchmark_writes_localisation_table_and_confusion(sim_dir, tmp_path) -> None:
    from watchdog.evaluation.benchmark import run_benchmark
    from watchdog.evaluation.report import build_report

    out = tmp_path / "bench"
    res = run_benchmark(
        "conveyor_sorting",
        out,
        ["tpc:scene"],
        data=sim_dir,
        alpha=0.2,
        sizes={"train": 8, "calib": 4, "test_per_mode": 2},
    )
    rec = res["results"][0]
    assert rec["localisation"]["overall"]["top1"] == 1.0
    md = (out / "results.md").read_text()
    assert "## Failure localisation" in md and "| drop / tpc:scene | 1 | 2 | 2 | 1.000 |" in md
    png = out / "localisation" / "tpc-scene.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    csv = (out / "results.csv").read_text().splitlines()
    header = csv[0].split(",")
    overall = next(r.split(",") for r in csv if ",overall," in r)
    assert overall[header.index("top1")] == "1.0"
    html = build_report(out).read_text()
    assert "localisation/tpc-scene.png" in html and "loc. top-1" in html


def test_annotated_video_rings_the_top_entity_at_the_alarm() -> None:
    from watchdog.evaluation.video import annotate

    ep = _ep(("a", "b", "gripper"), "drop", ("b",), eid="v")
    pos = np.zeros((T, 3, 2))
    pos[:, 0], pos[:, 1], pos[:, 2] = (8.0, 20.0), (40.0, 20.0), (24.0, 8.0)
    ep = ep.replace(positions=pos, image_size=(48, 64))
    frames = np.zeros((T, 48, 64, 3), np.uint8)
    score = np.r_[np.zeros(ONSET + 1), np.full(T - ONSET - 1, 2.0)]  # alarm at ONSET + 1
    ent = np.zeros((T, 3))
    ent[:, 2] = 9.0  # the gripper scores highest, but is never blamed
    ent[ONSET + 1 :, 1] = 2.0
    out = annotate(frames, ep, score, 1.0, ent)

    def ring(t, c, frames=out):  # whitish (anti-aliased) pixels of the ring around entity c
        x, y = pos[t, c].astype(int)
        return int((frames[t, y - 9 : y + 10, x - 9 : x + 10] > 150).all(-1).sum())

    assert ring(ONSET, 1) == 0 and ring(ONSET + 1, 1) > 10 and ring(T - 1, 1) > 10
    assert ring(ONSET + 1, 0) == 0  # nothing marks the other object
    assert not frames.any()  # the input frames are not drawn on
    plain = annotate(frames, ep, score, 1.0, None)  # no attribution: no ring
    assert ring(T - 1, 1, plain) == 0
