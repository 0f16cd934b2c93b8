"""Write episodes as one LeRobot v3.0 dataset directory (:func:`write`).

The writer first decides everything (:func:`_plan`: the episodes in file order, their task
strings, videos and data files; :func:`_columns`: the per-frame feature arrays and their
``info.json`` features), then writes the data parquet files, the videos, the statistics and the
metadata, in that order, into a temporary directory that replaces ``dst`` at the end.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import DatasetError
from watchdog.formats import _video
from watchdog.formats._common import SPLITS, json_default
from watchdog.formats.lerobot.layout import (
    ACTION,
    CHUNKS_SIZE,
    DATA_FILE_MB,
    DATA_PATH,
    EPISODES_PATH,
    IMAGE_PREFIX,
    INDEX_COLUMNS,
    LABEL,
    NS,
    STATE,
    TRACKS,
    TRACKS_VALID,
    VIDEO_PATH,
    WORLD,
    arrow,
    write_episode_table,
    write_info,
    write_tasks,
)
from watchdog.formats.lerobot.stats import feature_stats, index_stats, write_stats
from watchdog.formats.tracks import VideoRef
from watchdog.io.atomic import atomic_path

Stats = dict[str, dict[str, np.ndarray]]  # feature key -> statistic name -> values


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The episodes of the dataset in the order they are stored, and what they share.

    Attributes:
        order: (split, episode) in file order: split by split (train, calib, test).
        refs: Per episode, its videos by feature key (all episodes have the same keys).
        video_keys: The sorted video feature keys (``observation.images.<camera>``).
        languages: Task string -> task_index, in order of first appearance.
        fps: The dataset's recording rate; ``fps_info`` is it as ``info.json`` writes it.
        starts: Per episode, the dataset index of its first frame.
    """

    order: list[tuple[str, Episode]]
    refs: list[dict[str, VideoRef]]
    video_keys: list[str]
    languages: dict[str, int]
    fps: float
    fps_info: int | float
    starts: list[int]

    @property
    def total(self) -> int:
        """Frames in the dataset."""
        return sum(ep.T for _, ep in self.order)

    def task_index(self, i: int) -> int:
        """The task_index of episode ``i``."""
        return self.languages[_language(self.order[i][1])]


@dataclasses.dataclass(frozen=True)
class _Columns:
    """The per-frame feature columns.

    Attributes:
        arrays: Feature key -> per episode (T,) or (T, D) values, in column order.
        dtypes: Feature key -> stored dtype name.
        features: ``info.json`` ``features``; the video and index columns are added while
            writing.
    """

    arrays: dict[str, list[np.ndarray]]
    dtypes: dict[str, str]
    features: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class _Clips:
    """The videos written for one episode: its episodes-table columns and image statistics."""

    columns: dict[str, Any]
    stats: Stats


def write(
    splits: Mapping[str, Sequence[Episode]],
    dst: Path,
    *,
    overwrite: bool = False,
    videos: bool = True,
    video_root: Path | None = None,
) -> dict[str, Any]:
    """Write episodes as one LeRobot v3.0 dataset directory (atomically).

    Episodes are stored split by split (train, calib, test); ``info.json`` ``splits`` holds their
    index ranges and the episodes table a ``watchdog/split`` column. Positions, labels and every
    array survive exactly (float columns are float32 only where that is lossless).

    Args:
        splits: ``{"train": [...], "calib": [...], "test": [...]}``; all episodes share entity
            names, fps and which optional arrays they have.
        dst: Output directory; refused if it exists unless ``overwrite``.
        videos: Copy (or cut) the mp4s named by each episode's meta (see :func:`video_refs`).
        video_root: Base of relative video paths (the source dataset directory).

    Returns:
        ``{"path", "episodes", "frames", "splits": {split: n}, "videos": [keys]}``.
    """
    arrow()  # a missing pyarrow is the first thing said
    dst = Path(dst)
    plan = _plan(splits, dst, videos, video_root)
    cols = _columns(plan)
    files = _data_files(plan, cols)
    summary: dict[str, Any] = {
        "path": str(dst),
        "episodes": len(plan.order),
        "frames": plan.total,
        "splits": {s: len(splits.get(s, ())) for s in SPLITS if splits.get(s)},
        "videos": plan.video_keys,
    }
    with atomic_path(dst, overwrite=overwrite, directory=True) as tmp:
        for file_no, batch in enumerate(files):
            _write_data_file(tmp, file_no, batch, plan, cols)
        clips = _write_videos(tmp, plan, cols.features)
        ep_stats = [_episode_stats(plan, cols, i) | clips[i].stats for i in range(len(plan.order))]
        file_of = {i: file_no for file_no, batch in enumerate(files) for i in batch}
        rows = [
            _episode_row(plan, i, file_of[i], clips[i].columns, ep_stats[i])
            for i in range(len(plan.order))
        ]
        _write_meta(tmp, plan, cols, rows, ep_stats, splits)
    return summary


# ============================================================================ planning
def _language(ep: Episode) -> str:
    """The episode's task string (its language instruction, else the task name)."""
    return str(ep.meta.get("language_task") or ep.task)


def _plan(
    splits: Mapping[str, Sequence[Episode]], dst: Path, videos: bool, video_root: Path | None
) -> _Plan:
    """Order the episodes, check they can share one dataset, and find their videos."""
    order = [(s, ep) for s in SPLITS for ep in splits.get(s, ())]
    if not order:
        raise DatasetError(f"{dst}: no episodes to write")
    _check_uniform(order, dst)
    first = order[0][1]
    fps = first.fps
    refs = [video_refs(ep, video_root) if videos else {} for _, ep in order]
    video_keys = sorted(refs[0])
    for (_, ep), r in zip(order, refs, strict=True):
        if sorted(r) != video_keys:
            raise DatasetError(
                f"{dst}: episode {ep.episode_id!r} has videos {sorted(r)}, episode "
                f"{first.episode_id!r} has {video_keys}; pass --no-videos to leave them out"
            )
    languages: dict[str, int] = {}
    for _, ep in order:
        languages.setdefault(_language(ep), len(languages))
    starts = np.cumsum([0] + [ep.T for _, ep in order[:-1]]).tolist()
    return _Plan(
        order=order,
        refs=refs,
        video_keys=video_keys,
        languages=languages,
        fps=fps,
        fps_info=int(fps) if float(fps).is_integer() else fps,
        starts=[int(s) for s in starts],
    )


def _columns(plan: _Plan) -> _Columns:
    """The per-frame feature arrays, their stored dtypes and their ``info.json`` features."""
    order = plan.order
    first = order[0][1]
    C = len(first.entity_names)
    arrays: dict[str, list[np.ndarray]] = {
        TRACKS: [ep.positions.reshape(ep.T, 2 * C) for _, ep in order],
        TRACKS_VALID: [ep.valid for _, ep in order],
        LABEL: [ep.labels.astype(np.int64) for _, ep in order],
    }
    if first.world_positions is not None:
        arrays[WORLD] = [ep.world_positions.reshape(ep.T, 3 * C) for _, ep in order]  # type: ignore[union-attr]
    if first.proprio is not None:
        arrays[STATE] = [ep.proprio for _, ep in order]  # type: ignore[misc]
    if first.actions is not None:
        arrays[ACTION] = [ep.actions for _, ep in order]  # type: ignore[misc]
    dtypes = {TRACKS_VALID: "bool", LABEL: "int64"}
    for key in (TRACKS, WORLD, STATE, ACTION):
        if key in arrays:
            dtypes[key] = _float_dtype(arrays[key])
    return _Columns(arrays, dtypes, _features(plan, arrays, dtypes))


def _features(
    plan: _Plan, arrays: Mapping[str, list[np.ndarray]], dtypes: Mapping[str, str]
) -> dict[str, Any]:
    """``info.json`` features of the per-frame arrays (names per value, the tracks' pixel
    convention, image size and entity classes where every episode agrees)."""
    first = plan.order[0][1]
    names = first.entity_names
    feature_names = {
        TRACKS: [f"{n}.{a}" for n in names for a in "xy"],
        TRACKS_VALID: list(names),
        LABEL: None,
        WORLD: [f"{n}.{a}" for n in names for a in "xyz"],
    }
    if STATE in arrays:
        feature_names[STATE] = _names(first, "proprio_names", arrays[STATE][0].shape[1], "state")
    if ACTION in arrays:
        feature_names[ACTION] = _names(first, "action_names", arrays[ACTION][0].shape[1], "action")
    features: dict[str, Any] = {}
    for key, arrs in arrays.items():
        features[key] = {
            "dtype": dtypes[key],
            "shape": [_width(arrs)],
            "names": feature_names[key],
            "fps": plan.fps_info,
        }
    features[TRACKS]["info"] = _track_info(plan.order)
    return features


def _track_info(order: Sequence[tuple[str, Episode]]) -> dict[str, Any]:
    """The tracks feature's ``info``: pixel convention, and image size and entity classes when
    every episode has the same."""
    sizes = {ep.image_size for _, ep in order}
    classes = {tuple(ep.entity_classes.tolist()) for _, ep in order}
    track_info: dict[str, Any] = {"unit": "pixel", "order": "x (column), y (row) per entity"}
    if len(sizes) == 1:
        track_info["image_size"] = list(next(iter(sizes)))
    if len(classes) == 1:
        track_info["entity_classes"] = list(next(iter(classes)))
    return track_info


def _width(arrs: Sequence[np.ndarray]) -> int:
    """Values per frame of one feature."""
    return 1 if arrs[0].ndim == 1 else arrs[0].shape[1]


def _data_files(plan: _Plan, cols: _Columns) -> list[list[int]]:
    """The episodes of each data file: whole episodes, about ``DATA_FILE_MB`` per file."""
    row_bytes = 8 * sum(_width(a) for a in cols.arrays.values()) + 40
    per_file = max(1, DATA_FILE_MB * 2**20 // row_bytes)
    files: list[list[int]] = [[]]
    rows = 0
    for i, (_, ep) in enumerate(plan.order):
        if files[-1] and rows + ep.T > per_file:
            files.append([])
            rows = 0
        files[-1].append(i)
        rows += ep.T
    return files


# ============================================================================ data and videos
def _write_data_file(
    tmp: Path, file_no: int, batch: list[int], plan: _Plan, cols: _Columns
) -> None:
    """One ``data/chunk-*/file-*.parquet``: the frames of the episodes ``batch``."""
    pa, pq = arrow()
    table: dict[str, Any] = {}
    for key, arrs in cols.arrays.items():
        a = np.concatenate([arrs[i] for i in batch])
        if key == LABEL:
            table[key] = pa.array(a, type=pa.int64())
            continue
        dtype = cols.dtypes[key]
        typ = pa.bool_() if dtype == "bool" else pa.from_numpy_dtype(np.dtype(dtype))
        flat = pa.array(a.astype(dtype).reshape(-1), type=typ)
        table[key] = pa.FixedSizeListArray.from_arrays(flat, a.shape[1])
    lengths = [plan.order[i][1].T for i in batch]
    table["timestamp"] = pa.array(
        np.concatenate([np.arange(n) / plan.fps for n in lengths]).astype(np.float32)
    )
    table["frame_index"] = pa.array(
        np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    )
    table["episode_index"] = pa.array(np.repeat(np.asarray(batch, dtype=np.int64), lengths))
    g0 = plan.starts[batch[0]]
    table["index"] = pa.array(np.arange(g0, g0 + sum(lengths), dtype=np.int64))
    table["task_index"] = pa.array(
        np.repeat(np.asarray([plan.task_index(i) for i in batch], dtype=np.int64), lengths)
    )
    f = tmp / DATA_PATH.format(chunk_index=file_no // CHUNKS_SIZE, file_index=file_no % CHUNKS_SIZE)
    f.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(table), f)


def _write_videos(tmp: Path, plan: _Plan, features: dict[str, Any]) -> list[_Clips]:
    """Copy (or cut) every episode's videos, one mp4 per episode and key; add each video
    key's feature to ``features`` from the first episode's video."""
    out = []
    for i, (_, ep) in enumerate(plan.order):
        columns: dict[str, Any] = {}
        stats: Stats = {}
        for key in plan.video_keys:
            vf = tmp / VIDEO_PATH.format(
                video_key=key, chunk_index=i // CHUNKS_SIZE, file_index=i % CHUNKS_SIZE
            )
            vinfo = _video.export(plan.refs[i][key], vf, ep.T, plan.fps, ep.image_size)
            columns[f"videos/{key}/chunk_index"] = i // CHUNKS_SIZE
            columns[f"videos/{key}/file_index"] = i % CHUNKS_SIZE
            columns[f"videos/{key}/from_timestamp"] = 0.0
            columns[f"videos/{key}/to_timestamp"] = (
                vinfo["frames"] / vinfo["fps"] if vinfo["fps"] > 0 else ep.T / plan.fps
            )
            try:
                stats[key] = _video.frame_stats(vf)
            except DatasetError:  # a codec OpenCV cannot decode: no image statistics
                pass
            if key not in features:
                features[key] = _video_feature(vinfo, plan.fps_info)
        out.append(_Clips(columns, stats))
    return out


def _video_feature(vinfo: Mapping[str, Any], fps_info: int | float) -> dict[str, Any]:
    """The ``info.json`` feature of a video key, from one of its written videos."""
    return {
        "dtype": "video",
        "shape": [vinfo["height"], vinfo["width"], 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": vinfo["height"],
            "video.width": vinfo["width"],
            "video.codec": vinfo["codec"],
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": fps_info,
            "video.channels": 3,
            "has_audio": False,
        },
    }


# ============================================================================ statistics and metadata
def _episode_stats(plan: _Plan, cols: _Columns, i: int) -> Stats:
    """Statistics of episode ``i``'s feature and index columns (its videos' are added apart)."""
    ep = plan.order[i][1]
    stats = {key: feature_stats(arrs[i]) for key, arrs in cols.arrays.items()}
    return stats | index_stats(ep.T, plan.fps, i, plan.starts[i], plan.task_index(i))


def _episode_row(
    plan: _Plan, i: int, file_no: int, video_columns: Mapping[str, Any], stats: Stats
) -> dict[str, Any]:
    """Episode ``i``'s row of the episodes table: LeRobot's columns (where its frames and
    videos are, its statistics), then this project's ``watchdog/...`` fields."""
    split, ep = plan.order[i]
    start = plan.starts[i]
    row: dict[str, Any] = {
        "episode_index": i,
        "tasks": [_language(ep)],
        "length": ep.T,
        "data/chunk_index": file_no // CHUNKS_SIZE,
        "data/file_index": file_no % CHUNKS_SIZE,
        "dataset_from_index": start,
        "dataset_to_index": start + ep.T,
        **video_columns,
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
    }
    for key, st in stats.items():
        for name, val in st.items():
            row[f"stats/{key}/{name}"] = val.tolist()
    row.update(
        {
            NS + "episode_id": ep.episode_id,
            NS + "task": ep.task,
            NS + "split": split,
            NS + "failure": ep.failure,
            NS + "onset_step": -1 if ep.onset_step is None else ep.onset_step,
            NS + "seed": ep.seed,
            NS + "benign": list(ep.benign),
            NS + "fps": ep.fps,
            NS + "image_size": list(ep.image_size),
            NS + "entity_classes": ep.entity_classes.tolist(),
            NS + "meta": json.dumps(dict(ep.meta), sort_keys=True, default=json_default),
        }
    )
    return row


def _write_meta(
    tmp: Path,
    plan: _Plan,
    cols: _Columns,
    rows: list[dict[str, Any]],
    ep_stats: Sequence[Stats],
    splits: Mapping[str, Sequence[Episode]],
) -> None:
    """``meta/``: the episodes table, the tasks, ``stats.json`` and ``info.json``."""
    pa, pq = arrow()
    write_episode_table(pa, pq, rows, tmp / EPISODES_PATH.format(chunk_index=0, file_index=0))
    write_tasks(pa, pq, list(plan.languages), tmp / "meta" / "tasks.parquet")
    features = cols.features
    for key in INDEX_COLUMNS:
        dt = "float32" if key == "timestamp" else "int64"
        features[key] = {"dtype": dt, "shape": [1], "names": None, "fps": plan.fps_info}
    write_stats(tmp / "meta" / "stats.json", ep_stats)
    write_info(
        tmp,
        robot_type=plan.order[0][1].meta.get("robot_type"),
        episodes=len(plan.order),
        frames=plan.total,
        tasks=len(plan.languages),
        fps=plan.fps_info,
        splits=_split_ranges(splits),
        has_videos=bool(plan.video_keys),
        features=features,
    )


def _split_ranges(splits: Mapping[str, Sequence[Episode]]) -> dict[str, str]:
    """``info.json`` ``splits``: each non-empty split's episode index range ``"start:end"``."""
    ranges, a = {}, 0
    for s in SPLITS:
        n = len(splits.get(s, ()))
        if n:
            ranges[s] = f"{a}:{a + n}"
        a += n
    return ranges


# ============================================================================ helpers
def _float_dtype(arrays: Sequence[np.ndarray]) -> str:
    """``"float32"`` when every value survives a float32 round trip exactly, else ``"float64"``."""
    for a in arrays:
        if not np.array_equal(a.astype(np.float32).astype(np.float64), a):
            return "float64"
    return "float32"


def video_refs(ep: Episode, video_root: Path | None = None) -> dict[str, VideoRef]:
    """The videos an episode's meta points to: ``meta["videos"]`` (camera -> path or
    ``{"path", "from_timestamp", "to_timestamp"}``; a multi-view ``watchdog generate`` episode's
    views, issue 18 item 4), else ``meta["video"]`` (one path, camera ``main``). Keys become ``observation.images.<camera>``; relative paths are resolved against
    ``video_root``."""
    raw: dict[str, Any] = {}
    if isinstance(ep.meta.get("videos"), dict) and ep.meta["videos"]:
        # every view's (a multi-view episode's meta["video"] is one of them, its track camera's)
        raw.update(ep.meta["videos"])
    else:
        for k in ("video", "video_path"):
            if isinstance(ep.meta.get(k), str):
                raw.setdefault("main", ep.meta[k])
    out: dict[str, VideoRef] = {}
    for cam, val in raw.items():
        key = cam if cam.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + cam
        if isinstance(val, str):
            path, a, b = val, 0.0, None
        elif isinstance(val, dict) and isinstance(val.get("path"), str):
            path, a, b = (
                val["path"],
                float(val.get("from_timestamp") or 0.0),
                val.get("to_timestamp"),
            )
        else:
            raise DatasetError(
                f"episode {ep.episode_id!r}: meta video entry {cam!r} must be a path or "
                "{'path': ..., 'from_timestamp': ..., 'to_timestamp': ...}"
            )
        p = Path(path)
        if not p.is_absolute() and video_root is not None:
            p = Path(video_root) / p
        out[key] = VideoRef(p, a, None if b is None else float(b))
    return out


def _check_uniform(order: Sequence[tuple[str, Episode]], dst: Path) -> None:
    """Refuse episodes that cannot share one dataset (entities, fps, optional arrays)."""
    first = order[0][1]
    for _, ep in order[1:]:
        if ep.entity_names != first.entity_names:
            raise DatasetError(
                f"{dst}: episode {ep.episode_id!r} has entities {list(ep.entity_names)}, the "
                f"dataset holds {list(first.entity_names)}"
            )
        if ep.fps != first.fps:
            raise DatasetError(
                f"{dst}: episode {ep.episode_id!r} has fps {ep.fps:g}, the dataset {first.fps:g} "
                "(a LeRobot dataset has one fps)"
            )
        for field in ("world_positions", "actions", "proprio"):
            a, b = getattr(ep, field), getattr(first, field)
            if (a is None) != (b is None) or (a is not None and a.shape[1:] != b.shape[1:]):
                raise DatasetError(
                    f"{dst}: episode {ep.episode_id!r} field {field!r} has shape "
                    f"{None if a is None else a.shape[1:]}, episode {first.episode_id!r} has "
                    f"{None if b is None else b.shape[1:]}; every episode needs the same columns"
                )


def _names(ep: Episode, field: str, width: int, default: str) -> list[str]:
    """Feature names from ``meta[field]`` (``action_names`` / ``proprio_names``) if they fit."""
    given = ep.meta.get(field)
    if isinstance(given, list) and len(given) == width:
        return [str(n) for n in given]
    return [f"{default}_{i}" for i in range(width)]
