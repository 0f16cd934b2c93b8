"""The formats registry, split policy, robomimic and native I/O, ``watchdog convert``."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from watchdog.cli import main as cli_main
from watchdog.core.episode import Episode
from watchdog.core.errors import DatasetError, NotAvailableError, UnknownNameError
from watchdog.formats import (
    FORMATS,
    Tracks,
    detect_format,
    get_format,
    info_manifest,
    read_dataset,
    read_splits,
    set_track_provider,
    write_dataset,
)
from watchdog.formats._common import Pending, resolve_splits
from watchdog.io.dataset import write_split
from watchdog.testing.toy import toy_dataset


def simlike(ep: Episode, k: int) -> Episode:
    rng = np.random.default_rng([k, 3])
    valid = ep.valid.copy()
    valid[2:4, k % ep.C] = False
    return ep.replace(
        valid=valid,
        world_positions=rng.normal(size=(ep.T, ep.C, 3)),
        actions=None if k % 3 == 0 else rng.normal(size=(ep.T, 4)),
        proprio=rng.normal(size=(ep.T, 6)),
        meta={**ep.meta, "model_xml": "<mujoco model='toy'/>"},
    )


@pytest.fixture(scope="module")
def splits() -> dict[str, list[Episode]]:
    nom, fail = toy_dataset(8, 3, seed=2)
    eps = [simlike(e, i) for i, e in enumerate(nom + fail)]
    return {"train": eps[:4], "calib": eps[4:6], "test": eps[6:]}


def _digests(s):
    return {k: [e.digest() for e in v] for k, v in s.items() if v}


def test_registry_and_detection(tmp_path, splits):
    assert set(FORMATS) == {"native", "lerobot", "robomimic"}
    with pytest.raises(UnknownNameError, match="unknown dataset format 'parquet'.*native"):
        get_format("parquet")
    with pytest.raises(UnknownNameError):
        write_dataset(splits, tmp_path / "x", "zarr")
    write_dataset(splits, tmp_path / "nat", "native")
    write_dataset(splits, tmp_path / "rm.hdf5", "robomimic")
    assert detect_format(tmp_path / "nat") == "native"
    assert detect_format(tmp_path / "nat" / "test.h5") == "native"
    assert detect_format(tmp_path / "rm.hdf5") == "robomimic"
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a dataset directory"):
        detect_format(tmp_path / "empty")
    with pytest.raises(DatasetError, match="no such dataset"):
        detect_format(tmp_path / "nope")
    with pytest.raises(DatasetError, match="is a robomimic dataset, not lerobot"):
        read_splits(tmp_path / "rm.hdf5", fmt="lerobot")


def test_import_stays_light():
    import subprocess
    import sys

    code = "import watchdog.formats, sys; print(sorted(m for m in ('pyarrow', 'cv2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ----------------------------------------------------------------------------- split policy
def _pending(n_nom: int, n_fail: int, **kw) -> list[Pending]:
    def ep():
        raise AssertionError("not built")

    return [Pending(f"n{i}", False, ep, **kw) for i in range(n_nom)] + [
        Pending(f"f{i}", True, ep, **kw) for i in range(n_fail)
    ]


def test_split_policy_without_split_info():
    items = _pending(20, 5)
    out = resolve_splits(items)
    assert {s: len(v) for s, v in out.items()} == {"train": 12, "calib": 4, "test": 9}
    assert all(not p.is_failure for p in out["train"] + out["calib"])
    assert {p.episode_id for p in out["test"]} >= {f"f{i}" for i in range(5)}
    # deterministic and independent of the order episodes are read in
    again = resolve_splits(list(reversed(items)))
    assert {s: {p.episode_id for p in v} for s, v in out.items()} == {
        s: {p.episode_id for p in v} for s, v in again.items()
    }
    # dataset order is kept inside a split
    ids = [p.episode_id for p in out["train"]]
    assert ids == sorted(ids, key=lambda i: int(i[1:]))
    assert [len(v) for v in resolve_splits(_pending(1, 0)).values()] == [1, 0, 0]
    assert [len(v) for v in resolve_splits(_pending(3, 0)).values()] == [1, 1, 1]


def test_split_policy_train_pool_and_explicit():
    out = resolve_splits(_pending(8, 0, pool="train") + _pending(0, 2, split="test"))
    assert {s: len(v) for s, v in out.items()} == {"train": 6, "calib": 2, "test": 2}
    explicit = resolve_splits(_pending(4, 0, split="calib"))
    assert len(explicit["calib"]) == 4 and not explicit["train"]


def test_plain_list_uses_the_policy(tmp_path, splits):
    eps = [e for v in splits.values() for e in v]
    write_dataset(eps, tmp_path / "nat", "native")
    back = read_splits(tmp_path / "nat")
    assert sum(len(v) for v in back.values()) == len(eps)
    assert all(not e.is_failure for e in back["train"] + back["calib"])
    dup = [eps[0], eps[0]]
    with pytest.raises(DatasetError, match="duplicate episode ids"):
        write_dataset(dup, tmp_path / "dup", "native")


# ----------------------------------------------------------------------------- robomimic
def test_robomimic_round_trip_is_lossless(tmp_path, splits):
    f = tmp_path / "demo.hdf5"
    summary = write_dataset(splits, f, "robomimic")
    assert summary["splits"] == {"train": 4, "calib": 2, "test": 5}
    back = read_splits(f)
    assert _digests(back) == _digests(splits)
    for s in splits:
        for a, b in zip(splits[s], back[s], strict=True):
            assert a.summary() == b.summary() and a.meta == b.meta
            assert (a.actions is None) == (b.actions is None)
    with h5py.File(f) as h:
        data = h["data"]
        assert data.attrs["total"] == sum(e.T for v in splits.values() for e in v)
        assert json.loads(data.attrs["env_args"])["env_name"] == "toy_pick_place"
        g = data["demo_1"]
        ep = splits["train"][1]
        assert g.attrs["model_file"] == "<mujoco model='toy'/>" and g.attrs["num_samples"] == ep.T
        np.testing.assert_array_equal(g["states"][()], ep.world_positions.reshape(ep.T, -1))
        np.testing.assert_array_equal(g["obs/tracks"][()], ep.positions.reshape(ep.T, -1))
        assert g["actions"].shape == ep.actions.shape and g["dones"][-1] == 1
        assert [m.decode() for m in h["mask/valid"][()]] == ["demo_4", "demo_5"]
    m_rm = info_manifest(f)
    write_dataset(splits, tmp_path / "nat", "native")
    assert (
        m_rm["splits"]["test"]["episodes"]
        == info_manifest(tmp_path / "nat")["splits"]["test"]["episodes"]
    )


def _foreign_robomimic(path, n=3, T=12, masks=True, tracks=False):
    """A robosuite-style file: no watchdog attributes, no tracks."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}
        )
        data.attrs["total"] = n * T
        if tracks:
            data.attrs["entity_names"] = json.dumps(["cube", "eef"])
        for i in range(n):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = T
            g.attrs["model_file"] = "<mujoco/>"
            g["actions"] = rng.normal(size=(T, 7))
            g["states"] = rng.normal(size=(T, 32))
            g["obs/robot0_eef_pos"] = rng.normal(size=(T, 3))
            g["obs/robot0_gripper_qpos"] = rng.normal(size=(T, 2))
            g["obs/agentview_image"] = np.zeros((T, 16, 20, 3), np.uint8)
            if tracks:
                g["obs/tracks"] = rng.uniform(0, 16, size=(T, 4))
        if masks:
            f["mask/train"] = np.array([b"demo_0", b"demo_1"])
            f["mask/valid"] = np.array([b"demo_2"])


def test_foreign_robomimic_needs_perception_then_loads(tmp_path):
    f = tmp_path / "lift.hdf5"
    _foreign_robomimic(f)
    assert detect_format(f) == "robomimic"
    with pytest.raises(NotAvailableError, match=r"lift.hdf5: episode 0 has no entity tracks"):
        read_dataset(f, "train")

    def provider(req):
        assert req.extra["demo"].startswith("demo_") and req.fps == 20
        return Tracks(("cube", "eef"), np.full((req.length, 2, 2), 3.0), (16, 20))

    old = set_track_provider(provider)
    try:
        got = read_splits(f)
    finally:
        set_track_provider(old)
    assert [len(v) for v in got.values()] == [2, 1, 0]  # mask/train, mask/valid -> calib
    ep = got["calib"][0]
    assert ep.episode_id == "lift/demo_2" and ep.task == "Lift" and ep.image_size == (16, 20)
    assert ep.proprio.shape == (12, 5) and ep.actions.shape == (12, 7) and not ep.is_failure
    assert ep.meta["model_xml"] == "<mujoco/>" and ep.meta["env_args"]["env_name"] == "Lift"
    # with obs/tracks and entity_names it needs no perception; no masks -> the split policy
    g = tmp_path / "tracked.hdf5"
    _foreign_robomimic(g, n=5, masks=False, tracks=True)
    got = read_splits(g)
    assert [len(v) for v in got.values()] == [3, 1, 1]
    assert got["train"][0].entity_names == ("cube", "eef")


def test_robomimic_malformed(tmp_path, splits):
    f = tmp_path / "x.hdf5"
    with h5py.File(f, "w") as h:
        h.create_group("data")
    with pytest.raises(DatasetError, match="holds no demo_<i> groups"):
        read_dataset(f, "train")
    write_dataset(splits, f, "robomimic", overwrite=True)
    with h5py.File(f, "a") as h:
        del h["data/demo_0/labels"]
        h["data/demo_0/labels"] = np.zeros(3, np.int8)
    with pytest.raises(DatasetError, match=r"demo_0: 'labels' has 3 steps, the demo has"):
        read_dataset(f, "train")


# ----------------------------------------------------------------------------- native + convert
def test_native_single_file_keeps_its_split(tmp_path, splits):
    f = tmp_path / "some.h5"
    write_split(f, splits["calib"], meta={"split": "calib"})
    assert [e.digest() for e in read_dataset(f, "calib")] == [e.digest() for e in splits["calib"]]
    with pytest.raises(DatasetError, match="has no 'train' episodes"):
        read_dataset(f, "train")


def test_convert_cli_round_trip(tmp_path, capsys, splits):
    # LeRobot needs the same columns in every episode: give every episode actions
    splits = {
        s: [e if e.actions is not None else e.replace(actions=np.ones((e.T, 4))) for e in v]
        for s, v in splits.items()
    }
    nat = tmp_path / "nat"
    write_dataset(splits, nat, "native")
    lr, rm, back = tmp_path / "lr", tmp_path / "rm.hdf5", tmp_path / "back"
    from watchdog.cli.convert import main

    assert main(["--from", "native", "--to", "robomimic", str(nat), str(rm)]) == 0
    assert main(["--to", "lerobot", str(rm), str(lr)]) == 0
    assert cli_main(["convert", str(lr), str(back), "--to", "native"]) == 0
    out = capsys.readouterr().out
    assert '"from": "lerobot"' in out
    assert info_manifest(back)["splits"] == info_manifest(nat)["splits"] | {
        s: {**info_manifest(nat)["splits"][s], "file": str(back / f"{s}.h5")}
        for s in ("train", "calib", "test")
    }
    # errors are one line with exit code 1
    code = cli_main(["convert", str(lr), str(back), "--to", "native"])
    err = capsys.readouterr().err
    assert code == 1 and "already exists" in err and len(err.strip().splitlines()) == 1
    assert main(["--to", "native", "--overwrite", str(lr), str(back)]) == 0
    with pytest.raises(DatasetError, match="is a lerobot dataset, not robomimic"):
        main(["--from", "robomimic", "--to", "native", str(lr), str(tmp_path / "z")])
    with pytest.raises(SystemExit):
        main(["--to", "hdf9", str(lr), str(tmp_path / "z")])
