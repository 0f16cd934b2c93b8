"""The Table-3 ablation: pooling benchmark runs over seeds, its markdown, report and CLI."""

import json

import numpy as np
import pytest
from conftest import write_toy_splits
from hypothesis import given, settings
from hypothesis import strategies as st

from watchdog.cli import main
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.evaluation.ablation import METRICS, ablation_markdown, aggregate, load_runs
from watchdog.evaluation.benchmark import run_benchmark
from watchdog.evaluation.report import build_report

KEYS = [k for _, k in METRICS]


def _run(task, seed, values, alpha=0.05, seedless=("tpc",)):
    """A results.json-shaped dict: values = {detector: (tpr, tnr, aupr, mcc)}."""
    return {
        "task": task,
        "alpha": alpha,
        "model_seed": seed,
        "results": [
            {
                "detector": d,
                "model_seed": None if d in seedless else seed,
                "step": dict(zip(KEYS, v, strict=True)),
            }
            for d, v in values.items()
        ],
    }


unit = st.floats(0, 1, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(unit, unit, unit, unit), min_size=1, max_size=6))
def test_mean_and_std_match_numpy(per_seed):
    runs = [_run("table_setting", s, {"gnnt:cpu": v}) for s, v in enumerate(per_seed)]
    cell = aggregate(runs)["table_setting"]["gnnt:cpu"]
    arr = np.array(per_seed)
    assert cell["seeds"] == list(range(len(per_seed)))
    for j, k in enumerate(KEYS):
        assert cell[k]["mean"] == pytest.approx(arr[:, j].mean())
        if len(per_seed) == 1:
            assert cell[k]["std"] is None
        else:
            assert cell[k]["std"] == pytest.approx(arr[:, j].std(ddof=1))


def test_undefined_values_are_skipped_not_zeroed():
    runs = [
        _run("table_setting", 0, {"mlp": (0.5, 0.9, None, 0.2)}),
        _run("table_setting", 1, {"mlp": (0.7, 0.8, 0.6, float("nan"))}),
    ]
    cell = aggregate(runs)["table_setting"]["mlp"]
    assert cell["aupr"]["mean"] == pytest.approx(0.6) and cell["aupr"]["std"] is None
    assert cell["mcc"]["mean"] == pytest.approx(0.2)
    assert cell["tpr"]["mean"] == pytest.approx(0.6)


def _table_rows(md, heading):
    block = md.split(f"## {heading}")[1].split("\n## ")[0]
    return [r for r in block.splitlines() if r.startswith("|")]


def test_markdown_has_the_shape_of_table_3():
    vals = {
        "gnnt-mlp:cpu": (0.9, 0.5, 0.3, 0.3),
        "gnnt:cpu": (0.8, 0.98, 0.9, 0.85),
        "gnnt-gnn-only:cpu": (0.8, 0.9, 0.78, 0.7),
        "gnnt-transformer-only:cpu": (0.8, 0.87, 0.55, 0.6),
        "lopo:cpu": (0.5, 0.9, 0.4, 0.4),
        "tpc": (0.5, 0.9, 0.45, 0.4),
    }
    runs = [_run(t, s, vals) for t in ("table_setting", "conveyor_sorting") for s in (0, 1)]
    md = ablation_markdown(runs)
    rows = _table_rows(md, "Spatio-temporal architecture ablation (paper Table 3)")
    head = [c.strip() for c in rows[0].strip("|").split("|")]
    # the paper's column order: waste (conveyor) sorting first, then table setting; 4 metrics
    assert head == ["Method"] + [
        f"{t} {m}"
        for t in ("Conveyor-sorting", "Table-setting")
        for m in ("TPR ↑", "TNR ↑", "AUPR ↑", "MCC ↑")
    ]
    labels = [r.strip("|").split("|")[0].strip() for r in rows[2:]]
    assert labels == ["GnnT [cpu]", "Transformer only [cpu]", "GNN only [cpu]", "MLP [cpu]"]
    gnnt = [c.strip() for c in rows[2].strip("|").split("|")]
    # identical seeds: std 0; percentages; best mean of a column in bold (AUPR 90.0)
    assert gnnt[3] == "**90.0** ± 0.0" and gnnt[1] == "80.0 ± 0.0"
    mlp = [c.strip() for c in rows[5].strip("|").split("|")]
    assert mlp[1] == "**90.0** ± 0.0" and mlp[3] == "30.0 ± 0.0"
    other = _table_rows(md, "Other GnnT variants and detectors (same columns)")
    assert [r.strip("|").split("|")[0].strip() for r in other[2:]] == ["lopO (C.2) [cpu]", "tpc"]
    # TPC has no seed: its repeats are one value, shown without a spread; where lopO ties it
    # on the printed value, both are bold
    tpc = [c.strip() for c in other[3].strip("|").split("|")]
    lopo = [c.strip() for c in other[2].strip("|").split("|")]
    assert tpc[1:5] == ["**50.0**", "**90.0**", "**45.0**", "**40.0**"]
    assert lopo[1:5] == ["**50.0** ± 0.0", "**90.0** ± 0.0", "40.0 ± 0.0", "**40.0** ± 0.0"]
    assert "Conveyor-sorting: 2 run(s), seeds [0, 1]" in md


def test_missing_task_cell_is_a_dash():
    runs = [
        _run("table_setting", 0, {"gnnt": (0.1, 0.2, 0.3, 0.4), "gnnt-mlp": (0.1, 0.2, 0.1, 0.1)}),
        _run("conveyor_sorting", 0, {"gnnt": (0.1, 0.2, 0.3, 0.4)}),
    ]
    rows = _table_rows(ablation_markdown(runs), "Spatio-temporal architecture ablation")
    mlp = [c.strip() for c in rows[3].strip("|").split("|")]
    assert mlp[0] == "MLP" and mlp[1:5] == ["–"] * 4 and mlp[7] == "10.0"


def test_load_runs_errors(tmp_path):
    with pytest.raises(DatasetError, match=r"no results\.json"):
        load_runs([tmp_path])
    (tmp_path / "results.json").write_text("{trunc")
    with pytest.raises(DatasetError, match="invalid JSON"):
        load_runs([tmp_path])
    (tmp_path / "results.json").write_text(json.dumps({"task": "x"}))
    with pytest.raises(DatasetError, match="missing key 'alpha'"):
        load_runs([tmp_path])
    a, b = tmp_path / "a", tmp_path / "b"
    for d, alpha in ((a, 0.05), (b, 0.1)):
        d.mkdir()
        (d / "results.json").write_text(json.dumps(_run("t", 0, {}, alpha)))
    with pytest.raises(ConfigError, match="different alpha"):
        load_runs([a, b])
    with pytest.raises(ConfigError, match="no benchmark directories"):
        load_runs([])


@pytest.fixture(scope="module")
def toy_runs(tmp_path_factory):
    data = write_toy_splits(
        tmp_path_factory.mktemp("abl_data"), 40, 6, seed=5, n_train=16, n_calib=18
    )
    outs = []
    for s in (0, 1):
        out = tmp_path_factory.mktemp(f"abl_m{s}")
        run_benchmark(
            "toy_pick_place", out, ["gnnt-mlp:tiny", "tpc"], data=data, alpha=0.1, model_seed=s
        )
        outs.append(out)
    return outs


def test_model_seed_reaches_the_learned_detector_only(toy_runs):
    for s, out in enumerate(toy_runs):
        res = json.loads((out / "results.json").read_text())
        assert res["model_seed"] == s
        by = {r["detector"]: r for r in res["results"]}
        assert by["gnnt-mlp:tiny"]["model_seed"] == s
        assert by["tpc"]["model_seed"] is None  # TPC has no seed: nothing to vary
    r0, r1 = (json.loads((o / "results.json").read_text())["results"] for o in toy_runs)
    # a different seed trains a different model; the seedless TPC is identical
    assert r0[0]["step"]["aupr"] != r1[0]["step"]["aupr"]
    assert r0[1]["step"] == r1[1]["step"]


def test_cli_writes_table_and_report(toy_runs, tmp_path, capsys):
    out = tmp_path / "ablation"
    assert main(["ablation", *map(str, toy_runs), "--out", str(out)]) == 0
    md = (out / "ablation.md").read_text()
    assert md.strip() in capsys.readouterr().out
    cells = json.loads((out / "ablation.json").read_text())["cells"]
    assert cells["toy_pick_place"]["gnnt-mlp:tiny"]["seeds"] == [0, 1]
    assert "MLP [tiny]" in md
    html = build_report(out).read_text()
    assert "Spatio-temporal architecture ablation" in html and "<td>MLP [tiny]</td>" in html
    assert "ablation study" in html and "seeds [0, 1]" in html
    # a directory with neither results.json nor ablation.md is refused in one line
    with pytest.raises(DatasetError, match=r"no results\.json or ablation\.md"):
        build_report(tmp_path)


def test_bold_marker_becomes_html_and_is_escaped():
    from watchdog.evaluation.report import markdown_table_to_html

    t = markdown_table_to_html("| a | b |\n|---|---|\n| **9.0** ± 1.0 | <x> |")
    assert "<td><b>9.0</b> ± 1.0</td>" in t and "<td>&lt;x&gt;</td>" in t
