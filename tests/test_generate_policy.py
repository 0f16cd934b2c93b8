"""``watchdog generate --policy``: a learned policy's natural-failure dataset (issue #19 item 5)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import sim_tasks
from watchdog.cli import main
from watchdog.io.dataset import load_split, write_split

TASK = "conveyor_sorting"  # the shorter episodes
SIZE = (48, 64)


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("gp")
    write_split(
        root / "demos" / "train.h5",
        [sim_tasks.rollout(sim_tasks.make_scene(TASK), 3, image_size=SIZE)],
    )
    argv = ["policy", "train", "--task", TASK, "--data", str(root / "demos")]
    assert main([*argv, "--out", str(root / "p"), "--steps", "5", "--hidden", "16"]) == 0
    return root / "p"


def test_generate_policy_writes_the_natural_dataset_of_policy_generate(
    policy_dir, tmp_path, capsys
) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    gen = ["generate", "--task", TASK, "--policy", str(policy_dir), "--episodes", "2"]
    assert main([*gen, "--out", str(a), "--seed", "1"]) == 0
    pol = ["policy", "generate", "--policy", str(policy_dir), "--episodes", "2"]
    assert main([*pol, "--out", str(b), "--seed", "200001"]) == 0
    capsys.readouterr()
    man = json.loads((a / "manifest.json").read_text())
    assert [r["seed"] for r in man["episodes"]] == [200001, 200002]
    assert sum(man["modes"].values()) == 2 and man["distribution"] == "nominal"
    for row, ep in zip(man["episodes"], load_split(a / "test.h5"), strict=True):
        assert ep.failure == row["mode"] and ep.onset_step == row["onset_step"]
        assert ep.digest() == row["sha256"]
    other = json.loads((b / "manifest.json").read_text())
    assert [r["sha256"] for r in man["episodes"]] == [r["sha256"] for r in other["episodes"]]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--video"], "--video only apply to the scripted generator"),
        (["--failures", "drop", "--workers", "2"], "--failures, --workers only apply"),
        (["--task", "table_setting"], "trained on 'conveyor_sorting', not 'table_setting'"),
    ],
)
def test_generate_policy_refuses_scripted_options(
    policy_dir, tmp_path, capsys, extra, message
) -> None:
    argv = ["generate", "--task", TASK, "--policy", str(policy_dir), "--out", str(tmp_path / "x")]
    code = main([*argv, *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and message in err[0]
    assert not (tmp_path / "x").exists()
