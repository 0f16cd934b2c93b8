"""LeRobot formats: v3.0 round trips, a v2.1 BotFails-layout fixture, malformed datasets,
label sources, the perception hook and videos."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import sim_tasks

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from watchdog.cli import main as cli_main  # noqa: E402
from watchdog.core.episode import Episode, forward_fill  # noqa: E402
from watchdog.core.errors import DatasetError, NotAvailableError, WatchdogError  # noqa: E402
from watchdog.formats import (  # noqa: E402
    Tracks,
    detect_format,
    info_manifest,
    load_episodes,
    read_dataset,
    read_splits,
    set_track_provider,
    write_dataset,
)
from watchdog.formats import lerobot as lr  # noqa: E402
from watchdog.testing.toy import toy_dataset  # noqa: E402

FPS = 30
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
CAMS = ("observation.images.laptop", "observation.images.phone")


def simlike(ep: Episode, k: int) -> Episode:
    """A toy episode with the sim-only arrays filled in and a few occluded steps."""
    rng = np.random.default_rng([k, 7])
    T, C = ep.T, ep.C
    valid = ep.valid.copy()
    valid[3 + k % 5 : 8 + k % 5, k % C] = False
    pos = forward_fill(np.where(valid[..., None], ep.positions, np.nan), valid)
    return ep.replace(
        valid=valid,
        positions=pos,
        world_positions=rng.normal(size=(T, C, 3)),
        actions=rng.normal(size=(T, 5)),
        proprio=rng.normal(size=(T, 6)),
        meta={**ep.meta, "model_xml": "<mujoco model='toy'/>", "k": k},
    )


@pytest.fixture(scope="module")
def splits() -> dict[str, list[Episode]]:
    nom, fail = toy_dataset(9, 4, seed=5)
    eps = [simlike(e, i) for i, e in enumerate(nom + fail)]
    return {"train": eps[:5], "calib": eps[5:7], "test": eps[7:]}


def _digests(s: dict[str, list[Episode]]) -> dict[str, list[str]]:
    return {k: [e.digest() for e in v] for k, v in s.items() if v}


# ----------------------------------------------------------------------------- v3 round trip
def test_v3_round_trip_is_lossless(tmp_path, splits):
    dst = tmp_path / "lr"
    summary = write_dataset(splits, dst, "lerobot")
    assert summary["splits"] == {"train": 5, "calib": 2, "test": 6}
    assert detect_format(dst) == "lerobot"
    back = read_splits(dst)
    assert _digests(back) == _digests(splits)
    for s in splits:
        for a, b in zip(splits[s], back[s], strict=True):
            assert a.summary() == b.summary() and a.meta == b.meta and a.benign == b.benign
            np.testing.assert_array_equal(a.labels, b.labels)
    # the pipeline's loader dispatches to the reader, split by split
    assert [e.episode_id for e in load_episodes(dst, "calib")] == [
        e.episode_id for e in splits["calib"]
    ]
    # the same manifest as the native dataset (watchdog info --json)
    write_dataset(splits, tmp_path / "nat", "native")
    m_lr, m_nat = info_manifest(dst), info_manifest(tmp_path / "nat")
    for s in splits:
        assert m_lr["splits"][s]["episodes"] == m_nat["splits"][s]["episodes"]
        assert m_lr["splits"][s]["entity_names"] == m_nat["splits"][s]["entity_names"]


def test_v3_layout_follows_lerobot(tmp_path, splits):
    dst = tmp_path / "lr"
    write_dataset(splits, dst, "lerobot")
    info = json.loads((dst / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    n = sum(len(v) for v in splits.values())
    assert info["total_episodes"] == n and info["splits"] == {
        "train": "0:5",
        "calib": "5:7",
        "test": "7:13",
    }
    feats = info["features"]
    for key, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        assert feats[key] == {"dtype": dtype, "shape": [1], "names": None, "fps": 15}
    assert feats[lr.TRACKS]["names"][:2] == ["a.x", "a.y"] and feats[lr.TRACKS]["shape"] == [6]
    assert feats[lr.TRACKS_VALID]["dtype"] == "bool" and feats[lr.ACTION]["shape"] == [5]
    data = pq.read_table(dst / "data" / "chunk-000" / "file-000.parquet")
    assert data.schema.field("timestamp").type == pa.float32()
    for c in ("frame_index", "episode_index", "index", "task_index"):
        assert data.schema.field(c).type == pa.int64()
    assert data.num_rows == info["total_frames"]
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(data.num_rows))
    eps = pq.read_table(dst / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == list(range(n))
    assert all(e["dataset_to_index"] - e["dataset_from_index"] == e["length"] for e in eps)
    assert eps[1]["dataset_from_index"] == eps[0]["dataset_to_index"]
    assert {"data/chunk_index", "data/file_index", "tasks", "stats/action/mean"} <= set(eps[0])
    tasks = pq.read_table(dst / "meta" / "tasks.parquet")
    assert tasks.column_names == ["task_index", "task"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((dst / "meta" / "stats.json").read_text())
    assert len(stats[lr.TRACKS]["mean"]) == 6 and stats["index"]["count"] == [data.num_rows]
    allpos = np.concatenate([e.positions.reshape(e.T, -1) for v in splits.values() for e in v])
    np.testing.assert_allclose(stats[lr.TRACKS]["mean"], allpos.mean(0))
    np.testing.assert_allclose(stats[lr.TRACKS]["std"], allpos.std(0))


def test_v3_write_is_atomic_and_refuses_existing(tmp_path, splits):
    dst = tmp_path / "lr"
    write_dataset(splits, dst, "lerobot")
    with pytest.raises(DatasetError, match="already exists"):
        write_dataset(splits, dst, "lerobot")
    bad = {"train": [*splits["train"], splits["train"][0].replace(actions=None, episode_id="x")]}
    with pytest.raises(DatasetError, match="actions"):
        write_dataset(bad, dst, "lerobot", overwrite=True)
    assert len(read_splits(dst)["train"]) == 5  # the old dataset is untouched
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


def test_sim_rollout_round_trips(tmp_path):
    scene = sim_tasks.make_scene("table_setting")
    ep = sim_tasks.rollout(scene, 3)
    ep = ep.replace(meta={**ep.meta, "model_xml": scene.mjcf()})
    for fmt, dst in (("lerobot", tmp_path / "lr"), ("robomimic", tmp_path / "rm.hdf5")):
        write_dataset({"train": [ep]}, dst, fmt)
        (back,) = read_dataset(dst, "train")
        assert back.digest() == ep.digest() and back.summary() == ep.summary()
        assert back.meta == ep.meta
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["features"][lr.ACTION]["names"] == ep.meta["action_names"]
    import h5py

    with h5py.File(tmp_path / "rm.hdf5") as f:
        g = f["data/demo_0"]
        assert g.attrs["model_file"] == scene.mjcf()
        np.testing.assert_array_equal(g["states"][()], ep.world_positions.reshape(ep.T, -1))


# ----------------------------------------------------------------------------- v2.1 / BotFails
def _mp4(path: Path, n: int, h: int = 128, w: int = 128, fps: float = FPS, step: int = 3) -> None:
    """An mp4 of ``n`` flat gray frames, frame k at level ``step * k`` (mod 240)."""
    cv2 = pytest.importorskip("cv2")
    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for i in range(n):
        out.write(np.full((h, w, 3), (i * step) % 240, np.uint8))
    out.release()


def write_v21(
    root: Path,
    episodes: list[Episode],
    *,
    tracks: bool = True,
    label_column: bool = False,
    episode_fields: list[dict] | None = None,
    videos: bool = True,
    task: str = "Pick up the cube and place it in the box",
) -> Path:
    """A LeRobot v2.1 dataset like a BotFails one: SO-100, 30 fps, 6-D action/state, 2 cameras."""
    C = episodes[0].C
    features = {
        "action": {"dtype": "float32", "shape": [6], "names": JOINTS},
        "observation.state": {"dtype": "float32", "shape": [6], "names": JOINTS},
        **{
            cam: {
                "dtype": "video",
                "shape": [128, 128, 3],
                "names": ["height", "width", "channels"],
                "info": {"video.fps": FPS, "video.codec": "mpeg4"},
            }
            for cam in CAMS
        },
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    if tracks:
        names = [f"{n}.{a}" for n in episodes[0].entity_names for a in "xy"]
        features[lr.TRACKS] = {"dtype": "float32", "shape": [2 * C], "names": names}
        features[lr.TRACKS_VALID] = {"dtype": "bool", "shape": [C], "names": None}
    if label_column:
        features["label"] = {"dtype": "int64", "shape": [1], "names": None}
    info = {
        "codebase_version": "v2.1",
        "robot_type": "so100",
        "total_episodes": len(episodes),
        "total_frames": sum(e.T for e in episodes),
        "total_tasks": 1,
        "total_videos": 2 * len(episodes),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": lr.LEGACY_DATA_PATH,
        "video_path": lr.LEGACY_VIDEO_PATH,
        "features": features,
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": task}) + "\n")
    lines = []
    start = 0
    for i, ep in enumerate(episodes):
        row = {"episode_index": i, "tasks": [task], "length": ep.T}
        if episode_fields is not None:
            row.update(episode_fields[i])
        lines.append(json.dumps(row))
        T = ep.T
        g = ep.positions[:, -1]  # the gripper drives a fake 6-D joint state
        state = np.concatenate([g / 100, g[:, :1] / 50, np.sin(g / 30), g[:, 1:] / 80], 1)
        cols = {
            "action": pa.array(state.astype(np.float32).tolist(), type=pa.list_(pa.float32())),
            "observation.state": pa.array(
                state.astype(np.float32).tolist(), type=pa.list_(pa.float32())
            ),
            "timestamp": pa.array(np.arange(T, dtype=np.float32) / FPS),
            "frame_index": pa.array(np.arange(T, dtype=np.int64)),
            "episode_index": pa.array(np.full(T, i, np.int64)),
            "index": pa.array(np.arange(start, start + T, dtype=np.int64)),
            "task_index": pa.array(np.zeros(T, np.int64)),
        }
        if tracks:
            flat = ep.positions.reshape(T, 2 * C).astype(np.float32)
            cols[lr.TRACKS] = pa.array(flat.tolist(), type=pa.list_(pa.float32()))
            cols[lr.TRACKS_VALID] = pa.array(ep.valid.tolist(), type=pa.list_(pa.bool_()))
        if label_column:
            cols["label"] = pa.array(ep.labels.astype(np.int64))
        f = root / lr.LEGACY_DATA_PATH.format(episode_chunk=0, episode_index=i)
        f.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), f)
        if videos:
            for cam in CAMS:
                _mp4(
                    root
                    / lr.LEGACY_VIDEO_PATH.format(episode_chunk=0, video_key=cam, episode_index=i),
                    T,
                )
        start += T
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


def make_botfails(root: Path, *, n_train: int = 8, tracks: bool = True) -> dict[str, list[Episode]]:
    """normal_train/pick_expert, test/pick_anomaly and labels/pick_anomaly/*.csv."""
    nom, fail = toy_dataset(n_train + 3, 4, seed=9)
    train, test = nom[:n_train], nom[n_train:] + fail
    write_v21(root / "normal_train" / "pick_expert", train, tracks=tracks)
    write_v21(root / "test" / "pick_anomaly", test, tracks=tracks)
    lab = root / "labels" / "pick_anomaly"
    lab.mkdir(parents=True)
    for i, ep in enumerate(test):
        (lab / f"episode_{i:06d}_labels.csv").write_text("".join(f"{v}\n" for v in ep.labels))
    return {"train": train, "test": test}


@pytest.fixture(scope="module")
def botfails(tmp_path_factory) -> tuple[Path, dict[str, list[Episode]]]:
    root = tmp_path_factory.mktemp("botfails")
    return root, make_botfails(root)


def test_botfails_layout_loads_with_right_labels(botfails):
    root, src = botfails
    assert detect_format(root) == "lerobot"
    got = read_splits(root)
    # split policy: normal_train -> train 75 % / calib 25 %, test/ -> test
    assert len(got["train"]) == 6 and len(got["calib"]) == 2
    assert sorted(e.episode_id for e in got["train"] + got["calib"]) == sorted(
        f"pick_expert/episode_{i:06d}" for i in range(8)
    )
    assert not any(e.is_failure for e in got["train"] + got["calib"])
    test = got["test"]
    assert [e.episode_id for e in test] == [f"pick_anomaly/episode_{i:06d}" for i in range(7)]
    for want, ep in zip(src["test"], test, strict=True):
        np.testing.assert_array_equal(ep.labels, want.labels)
        assert ep.onset_step == want.onset_step and ep.is_failure == want.is_failure
        assert ep.failure == ("anomaly" if want.is_failure else "nominal")
        assert ep.meta["label_source"].startswith("csv:")
        np.testing.assert_allclose(ep.positions, want.positions, atol=1e-4)  # float32 columns
        assert ep.fps == FPS and ep.image_size == (128, 128) and ep.task == "pick"
        assert ep.actions.shape == (ep.T, 6) and ep.proprio.shape == (ep.T, 6)
        assert set(ep.meta["videos"]) == set(CAMS) and ep.meta["robot_type"] == "so100"
        assert ep.meta["action_names"] == JOINTS
    assert sum(e.is_failure for e in test) == 4
    # one dataset folder of the layout finds its labels too
    sub = read_dataset(root / "test" / "pick_anomaly", "test")
    assert [e.digest() for e in sub] == [e.digest() for e in test]


def test_botfails_converts_and_fits(botfails, tmp_path, capsys):
    root, _ = botfails
    out = tmp_path / "native"
    assert cli_main(["convert", str(root), str(out), "--from", "lerobot", "--to", "native"]) == 0
    assert json.loads(capsys.readouterr().out)["splits"] == {"train": 6, "calib": 2, "test": 7}
    assert (
        info_manifest(out)["splits"]["test"]["episodes"]
        == info_manifest(root)["splits"]["test"]["episodes"]
    )
    # LeRobot v2.1 -> v3 keeps the videos (copied per episode) and the labels
    v3 = tmp_path / "v3"
    assert cli_main(["convert", "--", "--to", "lerobot", str(root), str(v3)]) == 0
    capsys.readouterr()
    info = json.loads((v3 / "meta" / "info.json").read_text())
    assert info["features"][CAMS[0]]["dtype"] == "video" and info["video_path"] == lr.VIDEO_PATH
    assert (v3 / "videos" / CAMS[1] / "chunk-000" / "file-014.mp4").is_file()
    again = read_splits(v3)
    assert _digests(again) == _digests(read_splits(root))
    # fit straight from the BotFails root (load_episodes dispatches to the reader)
    model = tmp_path / "m"
    for argv in (
        ["fit", "--detector", "tpc", "--data", str(root), "--out", str(model)],
        ["calibrate", "--model", str(model), "--data", str(root), "--alpha", "0.2"],
        ["evaluate", "--model", str(model), "--data", str(v3), "--json", str(tmp_path / "r.json")],
    ):
        assert cli_main(argv) == 0, capsys.readouterr().err
    rec = json.loads((tmp_path / "r.json").read_text())
    assert "anomaly" in rec["per_failure"]


def test_botfails_without_tracks_needs_perception(tmp_path):
    root = tmp_path / "bf"
    src = make_botfails(root, n_train=3, tracks=False)
    with pytest.raises(NotAvailableError, match="perception") as exc:
        read_dataset(root, "test")
    msg = str(exc.value)
    assert "pick_anomaly" in msg and "\n" not in msg
    # the hook: a registered provider supplies the tracks from the episode's videos
    seen = []

    def provider(req):
        seen.append(req)
        assert set(req.videos) == set(CAMS) and all(v.path.is_file() for v in req.videos.values())
        T = req.length
        return Tracks(("cube", "gripper"), np.ones((T, 2, 2)), (128, 128), source="fake")

    old = set_track_provider(provider)
    try:
        test = read_dataset(root, "test")
    finally:
        set_track_provider(old)
    assert len(seen) == len(test) == 7 and test[0].entity_names == ("cube", "gripper")
    assert [e.onset_step for e in test] == [e.onset_step for e in src["test"]]
    assert test[0].meta["tracks_source"] == "fake"


def test_multi_task_botfails_root_needs_task(tmp_path):
    root = tmp_path / "bf"
    make_botfails(root, n_train=3)
    shutil.copytree(root / "normal_train" / "pick_expert", root / "normal_train" / "stack_expert")
    with pytest.raises(DatasetError, match="--task"):
        read_dataset(root, "train")
    assert {e.task for e in read_dataset(root, "train", task="stack")} == {"stack"}


# ----------------------------------------------------------------------------- label sources
def test_label_sources_column_episode_fields_and_next_success(tmp_path):
    nom, fail = toy_dataset(2, 2, seed=4)
    eps = nom + fail
    # per-frame column
    d = write_v21(tmp_path / "col", eps, label_column=True, videos=False)
    got = {e.episode_id: e for e in read_splits(d)["test"] + read_splits(d)["train"]}
    for i, want in enumerate(eps):
        ep = got.get(f"col/episode_{i:06d}")
        if ep is not None:
            np.testing.assert_array_equal(ep.labels, want.labels)
    fails = read_splits(d)["test"]
    assert sum(e.is_failure for e in fails) == 2 and fails[0].meta["label_source"] == "column:label"
    # per-episode fields: an onset, a named failure without onset, success = False
    fields = [{"onset_step": 5, "failure": "drop"}, {"failure": "slip"}, {"success": False}, {}]
    d = write_v21(tmp_path / "fld", eps, episode_fields=fields, videos=False)
    by = {e.episode_id[-1]: e for s in read_splits(d).values() for e in s}
    assert by["0"].onset_step == 5 and by["0"].failure == "drop"
    assert by["1"].onset_step == 0 and by["1"].failure == "slip" and "label_note" in by["1"].meta
    assert by["2"].onset_step == 0 and by["2"].failure == "failure"
    assert not by["3"].is_failure and by["3"].meta["label_source"] == "none"


def test_label_csv_header_and_non_monotone(tmp_path):
    from watchdog.formats.botfails import read_label_csv

    f = tmp_path / "episode_000000_labels.csv"
    f.write_text("frame_index,label\n0,0\n1,1\n2,1\n3,0\n")
    np.testing.assert_array_equal(read_label_csv(f, 4), [0, 1, 1, 0])
    f.write_text("0\n1\n2\n")
    with pytest.raises(DatasetError, match="row 3: value '2' is not 0/1"):
        read_label_csv(f)
    from watchdog.formats._common import labels_from_steps

    labels, onset, changed = labels_from_steps(np.array([0, 1, 1, 0]), "x")
    assert onset == 1 and changed == 1 and labels.tolist() == [0, 1, 1, 1]


# ----------------------------------------------------------------------------- malformed
def _one_line_cli_error(capsys, path: Path, tmp_path: Path) -> str:
    code = cli_main(["fit", "--detector", "tpc", "--data", str(path), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and err.startswith("watchdog: error:")
    return err


def test_missing_info_json(tmp_path, capsys, splits):
    d = tmp_path / "lr"
    write_dataset(splits, d, "lerobot")
    (d / "meta" / "info.json").unlink()
    with pytest.raises(DatasetError, match=r"meta/info.json: missing"):
        read_dataset(d, "train")
    assert "info.json" in _one_line_cli_error(capsys, d, tmp_path)


def test_wrong_codebase_version(tmp_path, capsys, splits):
    d = tmp_path / "lr"
    write_dataset(splits, d, "lerobot")
    f = d / "meta" / "info.json"
    f.write_text(json.dumps({**json.loads(f.read_text()), "codebase_version": "v1.6"}))
    with pytest.raises(DatasetError, match="codebase_version 'v1.6' is not supported"):
        read_dataset(d, "train")
    assert "v1.6" in _one_line_cli_error(capsys, d, tmp_path)


def test_label_length_mismatch(tmp_path, capsys):
    root = tmp_path / "bf"
    src = make_botfails(root, n_train=3)
    csv = root / "labels" / "pick_anomaly" / "episode_000002_labels.csv"
    csv.write_text(csv.read_text() + "1\n")
    T = src["test"][2].T
    with pytest.raises(DatasetError, match=rf"{T + 1} label rows, episode 2 has {T} steps") as e:
        read_dataset(root, "test")
    assert str(csv) in str(e.value)
    assert "label rows" in _one_line_cli_error(capsys, root, tmp_path)
    csv.unlink()
    with pytest.raises(DatasetError, match="missing label file for episode 2"):
        read_dataset(root, "test")


def test_frame_count_mismatch_and_split_missing(tmp_path, splits):
    d = tmp_path / "lr"
    write_dataset({"train": splits["train"]}, d, "lerobot")
    with pytest.raises(DatasetError, match="has no 'test' episodes"):
        read_dataset(d, "test")
    f = d / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(f)
    lengths = t["length"].to_numpy().copy()
    lengths[1] += 1
    pq.write_table(t.set_column(t.column_names.index("length"), "length", pa.array(lengths)), f)
    with pytest.raises(DatasetError, match="episode 1: .* frames, the episode metadata says"):
        read_dataset(d, "train")


def test_foreign_v3_without_watchdog_columns(tmp_path, splits):
    """A v3 dataset written by someone else: ids, task and labels from LeRobot's own fields."""
    d = tmp_path / "foreign"
    write_dataset(splits, d, "lerobot")
    f = d / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(f)
    pq.write_table(t.select([c for c in t.column_names if not c.startswith("watchdog/")]), f)
    got = read_splits(d)
    assert [len(v) for v in got.values()] == [5, 2, 6]  # info.json splits ranges are used
    ep = got["test"][-1]
    assert ep.episode_id == "foreign/episode_000012" and ep.task == "toy_pick_place"
    want = splits["test"][-1]
    np.testing.assert_array_equal(ep.labels, want.labels)
    np.testing.assert_array_equal(ep.positions, want.positions)
    assert ep.failure == "anomaly" and ep.meta["source"]["format"] == "lerobot"


# ----------------------------------------------------------------------------- videos
def test_v3_copies_episode_videos(tmp_path, splits):
    src = tmp_path / "src"
    eps = []
    for i, ep in enumerate(splits["test"][:2]):
        _mp4(src / f"ep{i}.mp4", ep.T, 48, 64, ep.fps)
        eps.append(ep.replace(meta={**ep.meta, "videos": {"front": f"ep{i}.mp4"}}))
    dst = tmp_path / "lr"
    write_dataset({"test": eps}, dst, "lerobot", video_root=src)
    info = json.loads((dst / "meta" / "info.json").read_text())
    ft = info["features"]["observation.images.front"]
    assert ft["dtype"] == "video" and ft["shape"] == [48, 64, 3]
    assert info["video_path"] == lr.VIDEO_PATH
    v = dst / "videos" / "observation.images.front" / "chunk-000" / "file-001.mp4"
    assert v.read_bytes() == (src / "ep1.mp4").read_bytes()
    stats = json.loads((dst / "meta" / "stats.json").read_text())
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    back = read_dataset(dst, "test")
    assert [e.digest() for e in back] == [e.digest() for e in eps]
    assert Path(back[1].meta["videos"]["observation.images.front"]["path"]) == v
    missing = [eps[0].replace(meta={**eps[0].meta, "videos": {"front": "nope.mp4"}})]
    with pytest.raises(DatasetError, match="nope.mp4: missing video file"):
        write_dataset({"test": missing}, tmp_path / "lr2", "lerobot", video_root=src)
    assert not (tmp_path / "lr2").exists()


# Why the real loader cannot run on this project's stack (conftest.CI_ALLOWED_SKIPS accepts it):
# lerobot-dataset 0.4.4 (the standalone LeRobotDataset; import name ``ledataset``) imports
# torchvision at module level, whose PyPI wheels are CUDA builds that fail next to CPU torch
# ("operator torchvision::nms does not exist"), and pins huggingface-hub<0.36, which no
# transformers 5 release accepts (pip: ResolutionImpossible, so it cannot go in an extra);
# 0.5.0 needs Python >= 3.12, numpy < 2.3 and torchvision < 0.26 (a CUDA torch < 2.11); the full
# ``lerobot`` 0.5 needs Python >= 3.12 too.
LEROBOT_UNAVAILABLE = (
    "lerobot-dataset unavailable: LeRobotDataset needs torchvision (no CPU wheel on PyPI) and "
    "huggingface-hub<0.36 (no transformers 5 accepts it)"
)


def _lerobot_dataset_cls():
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError:
        try:
            from ledataset.datasets.lerobot_dataset import LeRobotDataset
        except ImportError as exc:
            pytest.skip(f"{LEROBOT_UNAVAILABLE} ({exc})")
    return LeRobotDataset


def test_real_lerobot_dataset_reads_the_v3_export(tmp_path, splits):
    """The real ``LeRobotDataset`` reads every frame of what we write, and its window queries."""
    LeRobotDataset = _lerobot_dataset_cls()
    d = tmp_path / "lr"
    write_dataset(splits, d, "lerobot")
    ds = LeRobotDataset("local/watchdog", root=d)
    eps = [e for s in ("train", "calib", "test") for e in splits[s]]
    assert ds.num_episodes == len(eps) == 13 and len(ds) == sum(e.T for e in eps)
    assert ds.meta.info["splits"] == {"train": "0:5", "calib": "5:7", "test": "7:13"}
    k = 0
    for i, ep in enumerate(eps):
        for t in range(ep.T):
            item = ds[k]
            assert (int(item["episode_index"]), int(item["frame_index"])) == (i, t)
            assert item["task"] == "toy_pick_place" and int(item["label"]) == ep.labels[t]
            np.testing.assert_allclose(item[lr.TRACKS].numpy(), ep.positions[t].ravel(), 1e-6)
            assert item[lr.TRACKS_VALID].numpy().tolist() == ep.valid[t].tolist()
            np.testing.assert_allclose(item[lr.ACTION].numpy(), ep.actions[t], 1e-6)
            k += 1
    # a causal window through the loader's delta_timestamps, padded before the episode start
    win = LeRobotDataset(
        "local/watchdog", root=d, delta_timestamps={lr.TRACKS: [-2 / 15, -1 / 15, 0.0]}
    )
    first = win[0]
    assert first[lr.TRACKS].shape == (3, 6)
    assert first[f"{lr.TRACKS}_is_pad"].tolist() == [True, True, False]


def test_errors_are_watchdog_errors(tmp_path):
    (tmp_path / "meta").mkdir()
    with pytest.raises(WatchdogError):
        read_dataset(tmp_path, "train")


def test_v3_episodes_sharing_a_video_file_are_cut(tmp_path, splits):
    """LeRobot v3 packs episodes into one mp4; converting cuts each episode's span out."""
    cv2 = pytest.importorskip("cv2")
    eps = splits["train"][:2]
    d = tmp_path / "packed"
    write_dataset({"train": eps}, d, "lerobot")
    key = "observation.images.top"
    total = sum(e.T for e in eps)
    _mp4(
        d / lr.VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0), total, 48, 64, 15, 20
    )
    info_f = d / "meta" / "info.json"
    info = json.loads(info_f.read_text())
    info["video_path"] = lr.VIDEO_PATH
    info["features"][key] = {
        "dtype": "video",
        "shape": [48, 64, 3],
        "names": ["height", "width", "channels"],
    }
    info_f.write_text(json.dumps(info))
    f = d / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(f)
    t0 = eps[0].T / eps[0].fps
    for name, vals in (
        ("chunk_index", [0, 0]),
        ("file_index", [0, 0]),
        ("from_timestamp", [0.0, t0]),
        ("to_timestamp", [t0, total / eps[0].fps]),
    ):
        t = t.append_column(f"videos/{key}/{name}", pa.array(vals))
    pq.write_table(t, f)
    out = tmp_path / "cut"
    write_dataset(read_splits(d), out, "lerobot")
    for i, ep in enumerate(eps):
        v = out / lr.VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=i)
        cap = cv2.VideoCapture(str(v))
        frames = []
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            frames.append(fr.mean())
        cap.release()
        assert len(frames) == ep.T
        k0 = 0 if i == 0 else eps[0].T  # frame k has level 20k mod 240; re-encoding costs ~6
        want = [(20 * k0) % 240, (20 * (k0 + ep.T - 1)) % 240]
        assert abs(frames[0] - want[0]) < 10 and abs(frames[-1] - want[1]) < 10
