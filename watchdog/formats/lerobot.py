"""LeRobot datasets from a local directory: read v3.0 and v2.x (v2.0, v2.1), write v3.0.

Layouts (``LeRobotDataset`` conventions)::

    v3.0  meta/info.json, meta/stats.json, meta/tasks.parquet,
          meta/episodes/chunk-000/file-000.parquet     one row per episode
          data/chunk-000/file-000.parquet              the frames of many episodes
          videos/<video_key>/chunk-000/file-000.mp4
    v2.1  meta/info.json, meta/episodes.jsonl, meta/tasks.jsonl,
          data/chunk-000/episode_000000.parquet        the frames of one episode
          videos/chunk-000/<video_key>/episode_000000.mp4

Column convention for entity tracks (per frame; see ``docs/formats.md``)::

    observation.tracks              (2C,) float   x0, y0, x1, y1, ... in pixels (x = column)
    observation.tracks_valid        (C,)  bool    whether entity c was observed (optional)
    observation.environment_state   (3C,) float   world positions, metres (optional)
    observation.state               (P,)  float   proprioception -> Episode.proprio
    action                          (A,)  float   -> Episode.actions
    label                           ()    int64   0/1 failure step label (optional)

Entity names come from ``features["observation.tracks"]["names"]`` (``"<entity>.x"``,
``"<entity>.y"``, ...). Per-episode fields this project writes (and reads back, for lossless
round trips) live in the episodes table under ``watchdog/...``. pyarrow is imported lazily.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import NOMINAL, Episode, EpisodeError, forward_fill
from watchdog.core.errors import DatasetError, NotAvailableError
from watchdog.formats import botfails
from watchdog.formats._common import (
    SPLITS,
    Pending,
    canonical_split,
    failure_name,
    json_default,
    labels_from_steps,
    onset_labels,
)
from watchdog.formats.tracks import TrackRequest, VideoRef, tracks_from_perception
from watchdog.io.atomic import atomic_path

CODEBASE_VERSION = "v3.0"
READABLE_VERSIONS = ("v2.0", "v2.1", "v3.0")
CHUNKS_SIZE = 1000
DATA_FILE_MB = 100
VIDEO_FILE_MB = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
LEGACY_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
LEGACY_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"

TRACKS = "observation.tracks"
TRACKS_VALID = "observation.tracks_valid"
WORLD = "observation.environment_state"
STATE = "observation.state"
ACTION = "action"
LABEL = "label"
IMAGE_PREFIX = "observation.images."
#: Per-frame 0/1 label columns, in the order they are looked for.
LABEL_COLUMNS = ("label", "labels", "failure_label", "anomaly_label", "is_anomaly", "anomaly")
NEXT_SUCCESS = "next.success"
NS = "watchdog/"
_INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

# Per-episode fields of foreign datasets that carry failure labels, in the order looked for.
_FAILURE_FIELDS = ("failure", "failure_mode", "failure_type", "anomaly_type")
_ONSET_FIELDS = ("onset_step", "failure_onset", "anomaly_onset", "failure_onset_step")
_SUCCESS_FIELDS = ("success", "is_success", "episode_success")
_ANOMALY_FIELDS = ("is_anomaly", "anomaly", "is_failure", "failed")


def _arrow() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise NotAvailableError(
            "LeRobot datasets need pyarrow: pip install 'robot-watchdog[data]'"
        ) from None
    return pa, pq


def is_lerobot_dir(path: Path) -> bool:
    """A directory with ``meta/`` or ``data/`` (a LeRobot dataset, possibly malformed)."""
    p = Path(path)
    return p.is_dir() and ((p / "meta").is_dir() or (p / "data").is_dir())


def load_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a LeRobot dataset, checked for the fields the reader needs."""
    f = Path(root) / "meta" / "info.json"
    if not f.is_file():
        raise DatasetError(f"{f}: missing; not a LeRobot dataset (meta/info.json is required)")
    try:
        info = json.loads(f.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{f}: not valid JSON ({exc})") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{f}: must hold a JSON object")
    version = info.get("codebase_version")
    if version not in READABLE_VERSIONS:
        raise DatasetError(
            f"{f}: codebase_version {version!r} is not supported (expected one of "
            f"{list(READABLE_VERSIONS)})"
        )
    for key in ("fps", "features"):
        if key not in info:
            raise DatasetError(f"{f}: missing field {key!r}")
    if not isinstance(info["features"], dict):
        raise DatasetError(f"{f}: 'features' must be an object")
    try:
        fps = float(info["fps"])
    except (TypeError, ValueError):
        fps = math.nan
    if not (math.isfinite(fps) and fps > 0):
        raise DatasetError(f"{f}: fps {info['fps']!r} must be a positive number")
    return info


# ============================================================================ column helpers
def _to_numpy(col: Any, name: str, where: object) -> np.ndarray:
    """A pyarrow column -> (N,) for scalars or (N, D) for list columns; nulls -> NaN (floats)."""
    pa, _ = _arrow()
    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        n = len(arr)
        if arr.null_count:
            raise DatasetError(f"{where}: column {name!r} has {arr.null_count} null rows")
        if pa.types.is_fixed_size_list(t):
            width = t.list_size
        else:
            lengths = np.asarray(arr.value_lengths().to_numpy(zero_copy_only=False))
            if n and (lengths != lengths[0]).any():
                raise DatasetError(f"{where}: column {name!r} has rows of different lengths")
            width = int(lengths[0]) if n else 0
        flat = arr.flatten()
        if pa.types.is_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
            raise DatasetError(f"{where}: column {name!r} is nested deeper than one list level")
        values = np.asarray(flat.to_numpy(zero_copy_only=False))
        return values.reshape(n, width)
    return np.asarray(arr.to_numpy(zero_copy_only=False))


def _entity_names(features: Mapping[str, Any], C: int) -> tuple[str, ...]:
    """Entity names from the features' ``names`` (``a.x, a.y, ...`` or ``a, b, ...``)."""

    def listed(key: str) -> list[str] | None:
        names = features.get(key, {}).get("names")
        if isinstance(names, dict):  # {"motors": [...]} style
            names = next(iter(names.values()), None)
        return [str(n) for n in names] if isinstance(names, list) else None

    tn = listed(TRACKS)
    if tn is not None and len(tn) == 2 * C:
        base = [re.sub(r"[._](x|y|u|v|col|row)$", "", n) for n in tn]
        if base[0::2] == base[1::2]:
            return tuple(base[0::2])
    if tn is not None and len(tn) == C:
        return tuple(tn)
    vn = listed(TRACKS_VALID)
    if vn is not None and len(vn) == C:
        return tuple(vn)
    return tuple(f"entity_{c}" for c in range(C))


def _image_size(features: Mapping[str, Any]) -> tuple[int, int] | None:
    info = features.get(TRACKS, {}).get("info") or {}
    if isinstance(info, dict) and isinstance(info.get("image_size"), list | tuple):
        h, w = info["image_size"]
        return int(h), int(w)
    for ft in features.values():
        if isinstance(ft, dict) and ft.get("dtype") in ("video", "image"):
            shape = list(ft.get("shape", []))
            names = ft.get("names") or []
            if len(shape) == 3:
                if names and str(names[0]).startswith("channel"):
                    return int(shape[1]), int(shape[2])
                return int(shape[0]), int(shape[1])
    return None


def _field(row: Mapping[str, Any], names: Sequence[str]) -> Any:
    for n in names:
        for key in (NS + n, n):
            v = row.get(key)
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                return v
    return None


def _as_bool(v: Any) -> bool | None:
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | float | np.integer | np.floating):
        return bool(v)
    if isinstance(v, str):
        t = v.strip().lower()
        if t in ("true", "1", "yes", "success", "succeeded"):
            return True
        if t in ("false", "0", "no", "failure", "failed", "fail"):
            return False
    return None


# ============================================================================ reading
class _Source:
    """One LeRobot dataset directory: info, episode rows, task strings, cached frame tables."""

    def __init__(self, root: Path, member: botfails.Member | None = None) -> None:
        self.root = Path(root)
        self.member = member or botfails.member_of(self.root)
        self.info = load_info(self.root)
        self.version: str = self.info["codebase_version"]
        self.v3 = self.version.startswith("v3")
        self.features: dict[str, Any] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.chunks_size = int(self.info.get("chunks_size") or CHUNKS_SIZE)
        self.tasks = self._load_tasks()
        self.rows = self._load_episode_rows()
        self.video_keys = [k for k, ft in self.features.items() if ft.get("dtype") == "video"]
        self._tables: dict[Path, tuple[dict[str, np.ndarray], dict[int, np.ndarray]]] = {}
        langs = {self._language(r) for r in self.rows} - {None}
        self.common_language: str | None = langs.pop() if len(langs) == 1 else None

    # -- metadata
    def _load_tasks(self) -> dict[int, str]:
        _, pq = _arrow()
        if self.v3:
            f = self.root / "meta" / "tasks.parquet"
            if not f.is_file():
                return {}
            try:
                t = pq.read_table(f)
            except Exception as exc:
                raise DatasetError(f"{f}: unreadable parquet ({exc})") from None
            cols = t.column_names
            if "task_index" not in cols:
                raise DatasetError(f"{f}: missing column 'task_index'")
            strings = [c for c in cols if c != "task_index"]
            if not strings:
                return {}
            idx = t.column("task_index").to_pylist()
            names = t.column("task" if "task" in strings else strings[0]).to_pylist()
            return {int(i): str(n) for i, n in zip(idx, names, strict=True)}
        f = self.root / "meta" / "tasks.jsonl"
        out: dict[int, str] = {}
        for rec in self._jsonl(f, required=False):
            if "task_index" in rec and "task" in rec:
                out[int(rec["task_index"])] = str(rec["task"])
        return out

    def _jsonl(self, f: Path, required: bool) -> list[dict[str, Any]]:
        if not f.is_file():
            if required:
                raise DatasetError(f"{f}: missing (a LeRobot {self.version} dataset needs it)")
            return []
        out = []
        for i, line in enumerate(f.read_text().splitlines()):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise DatasetError(f"{f}: line {i + 1}: invalid JSON ({exc.msg})") from None
            if not isinstance(rec, dict):
                raise DatasetError(f"{f}: line {i + 1}: not a JSON object")
            out.append(rec)
        return out

    def _load_episode_rows(self) -> list[dict[str, Any]]:
        if self.v3:
            _, pq = _arrow()
            d = self.root / "meta" / "episodes"
            files = sorted(d.glob("*/*.parquet")) if d.is_dir() else []
            if not files:
                raise DatasetError(
                    f"{d}: no episode metadata (meta/episodes/chunk-*/file-*.parquet)"
                )
            rows: list[dict[str, Any]] = []
            for f in files:
                try:
                    schema = pq.read_schema(f)
                    cols = [c for c in schema.names if not c.startswith("stats/")]
                    rows.extend(pq.read_table(f, columns=cols).to_pylist())
                except DatasetError:
                    raise
                except Exception as exc:
                    raise DatasetError(f"{f}: unreadable parquet ({exc})") from None
            need: tuple[str, ...] = (
                "episode_index",
                "length",
                "data/chunk_index",
                "data/file_index",
            )
        else:
            f = self.root / "meta" / "episodes.jsonl"
            rows = self._jsonl(f, required=True)
            need = ("episode_index", "length")
        where = self.root / "meta" / ("episodes" if self.v3 else "episodes.jsonl")
        for r in rows:
            missing = [k for k in need if r.get(k) is None]
            if missing:
                raise DatasetError(
                    f"{where}: episode {r.get('episode_index')!r} lacks {missing[0]!r}"
                )
        rows.sort(key=lambda r: int(r["episode_index"]))
        if not rows:
            raise DatasetError(f"{where}: no episodes")
        return rows

    def _language(self, row: Mapping[str, Any]) -> str | None:
        tasks = row.get("tasks")
        if isinstance(tasks, list) and tasks:
            return str(tasks[0])
        if isinstance(tasks, str):
            return tasks
        if len(self.tasks) == 1:
            return next(iter(self.tasks.values()))
        return None

    # -- frames
    def data_file(self, row: Mapping[str, Any]) -> Path:
        idx = int(row["episode_index"])
        if self.v3:
            tpl = self.info.get("data_path") or DATA_PATH
            rel = tpl.format(
                chunk_index=int(row["data/chunk_index"]), file_index=int(row["data/file_index"])
            )
        else:
            tpl = self.info.get("data_path") or LEGACY_DATA_PATH
            rel = tpl.format(episode_chunk=idx // self.chunks_size, episode_index=idx)
        return self.root / rel

    def _columns(self, f: Path) -> tuple[dict[str, np.ndarray], dict[int, np.ndarray]]:
        """The wanted columns of one data file as numpy, and episode_index -> row numbers
        (both cached: a v3 file holds many episodes)."""
        if f not in self._tables:
            _, pq = _arrow()
            if not f.is_file():
                raise DatasetError(f"{f}: missing data file")
            wanted = {
                *_INDEX_COLUMNS,
                TRACKS,
                TRACKS_VALID,
                WORLD,
                STATE,
                ACTION,
                NEXT_SUCCESS,
                *LABEL_COLUMNS,
            }
            try:
                names = pq.read_schema(f).names
                t = pq.read_table(f, columns=[c for c in names if c in wanted])
            except Exception as exc:
                raise DatasetError(f"{f}: unreadable parquet ({exc})") from None
            cols = {c: _to_numpy(t.column(c), c, f) for c in t.column_names}
            groups: dict[int, np.ndarray] = {}
            if "episode_index" in cols:
                ep_col = cols["episode_index"].astype(np.int64)
                order = np.argsort(ep_col, kind="stable")
                uniq, starts = np.unique(ep_col[order], return_index=True)
                for e, rows in zip(uniq, np.split(order, starts[1:]), strict=True):
                    groups[int(e)] = rows
            self._tables[f] = (cols, groups)
        cols, groups = self._tables[f]
        return cols, groups

    def frames(self, row: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """The per-frame columns of one episode, ordered by frame_index: name -> (T,) or (T, D)."""
        idx = int(row["episode_index"])
        f = self.data_file(row)
        cols, groups = self._columns(f)
        where = f"{f}: episode {idx}"
        if "episode_index" in cols:
            sel = groups.get(idx, np.zeros(0, np.int64))
        else:
            sel = np.arange(len(next(iter(cols.values()))) if cols else 0)
        if "frame_index" in cols:
            fi = cols["frame_index"][sel]
            order = np.argsort(fi, kind="stable")
            sel, fi = sel[order], fi[order]
            if not np.array_equal(fi, np.arange(len(fi))):
                raise DatasetError(f"{where}: frame_index is not 0..{len(fi) - 1}")
        T = int(row["length"])
        if len(sel) != T:
            raise DatasetError(f"{where}: {len(sel)} frames, the episode metadata says {T}")
        return {c: a[sel] for c, a in cols.items()}

    def videos(self, row: Mapping[str, Any]) -> dict[str, VideoRef]:
        idx = int(row["episode_index"])
        out: dict[str, VideoRef] = {}
        tpl = self.info.get("video_path") or (VIDEO_PATH if self.v3 else LEGACY_VIDEO_PATH)
        for key in self.video_keys:
            if self.v3:
                ci, fi = row.get(f"videos/{key}/chunk_index"), row.get(f"videos/{key}/file_index")
                if ci is None or fi is None:
                    continue
                rel = tpl.format(video_key=key, chunk_index=int(ci), file_index=int(fi))
                start = float(row.get(f"videos/{key}/from_timestamp") or 0.0)
                end = row.get(f"videos/{key}/to_timestamp")
                out[key] = VideoRef(self.root / rel, start, None if end is None else float(end))
            else:
                rel = tpl.format(
                    episode_chunk=idx // self.chunks_size, video_key=key, episode_index=idx
                )
                out[key] = VideoRef(self.root / rel)
        return out

    # -- per-episode decisions
    def episode_id(self, row: Mapping[str, Any]) -> str:
        own = row.get(NS + "episode_id")
        if own:
            return str(own)
        return f"{self.root.name}/episode_{int(row['episode_index']):06d}"

    def task(self, row: Mapping[str, Any]) -> str:
        own = row.get(NS + "task")
        if own:
            return str(own)
        if self.member.group:
            return self.member.task
        return self.common_language or self.root.name

    def split(self, row: Mapping[str, Any]) -> tuple[str | None, str | None]:
        """(explicit split, pool) of one episode."""
        own = canonical_split(row.get(NS + "split"))
        if own is not None:
            return own, None
        idx = int(row["episode_index"])
        ranges = self._split_ranges()
        if ranges:
            names = {canonical_split(n) for n in ranges.values()}
            for (a, b), name in ranges.items():
                if a <= idx < b:
                    s = canonical_split(name)
                    if s == "train" and "calib" not in names:
                        return None, "train"
                    return s, None
        g = self.member.group
        if g == "train-pool":
            return None, "train"
        if g in SPLITS:
            return g, None
        return None, None

    def _split_ranges(self) -> dict[tuple[int, int], str]:
        raw = self.info.get("splits") or {}
        if not isinstance(raw, dict):
            return {}
        out: dict[tuple[int, int], str] = {}
        for name, rng in raw.items():
            if canonical_split(name) is None:
                continue
            m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", str(rng))
            if m is None:
                raise DatasetError(
                    f"{self.root / 'meta' / 'info.json'}: splits[{name!r}] = {rng!r} is not 'start:end'"
                )
            out[(int(m[1]), int(m[2]))] = name
        if {canonical_split(n) for n in out.values()} <= {"train"}:
            return {}  # LeRobot's default {"train": "0:N"} says nothing about splits
        return out

    def labels(
        self, row: Mapping[str, Any], frames: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, int | None, str, dict[str, Any]]:
        """(labels, onset_step, failure, notes) of one episode from the first source found."""
        idx = int(row["episode_index"])
        T = int(row["length"])
        notes: dict[str, Any] = {}
        raw: np.ndarray | None = None
        lab_dir = self.member.labels_dir
        if lab_dir is not None:
            csv = botfails.label_csv_path(lab_dir, idx)
            if csv.is_file():
                raw = botfails.read_label_csv(csv, T, idx)
                notes["label_source"] = f"csv:{csv}"
            elif any(lab_dir.glob("episode_*_labels.csv")):
                raise DatasetError(f"{csv}: missing label file for episode {idx}")
        if raw is None:
            col = next((c for c in LABEL_COLUMNS if c in frames), None)
            if col is not None:
                raw = frames[col]
                notes["label_source"] = f"column:{col}"
                if raw.ndim == 2 and raw.shape[1] == 1:
                    raw = raw[:, 0]
                if raw.dtype.kind == "f" and np.isnan(raw).any():
                    raise DatasetError(f"{self.data_file(row)}: episode {idx}: {col!r} has NaN")
        onset_field = _field(row, _ONSET_FIELDS)
        onset_given: int | None = None
        if onset_field is not None:
            onset_given = int(onset_field)
            onset_given = None if onset_given < 0 else onset_given
        fname = _field(row, _FAILURE_FIELDS)
        where = f"{self.root}: episode {idx}"
        if raw is not None:
            labels, onset, changed = labels_from_steps(raw, where + f" ({notes['label_source']})")
            if changed:
                notes["labels_normalised_steps"] = changed
            if onset_field is not None and onset_given != onset:
                raise DatasetError(
                    f"{where}: step labels start at {onset}, the episode field says onset_step "
                    f"{onset_given}"
                )
            if onset is None:
                return labels, None, NOMINAL, notes
            return labels, onset, failure_name(fname, "anomaly"), notes
        if onset_field is not None:
            if onset_given is not None and not 0 <= onset_given < T:
                raise DatasetError(f"{where}: onset_step {onset_given} is outside [0, {T})")
            notes["label_source"] = "episode:onset_step"
            return (
                onset_labels(T, onset_given),
                onset_given,
                NOMINAL if onset_given is None else failure_name(fname, "failure"),
                notes,
            )
        whole = "episode-level label without onset: every step labelled 1"
        if isinstance(fname, str) and fname and fname != NOMINAL:
            notes.update(label_source="episode:failure", label_note=whole)
            return onset_labels(T, 0), 0, fname, notes
        anomaly = _as_bool(_field(row, _ANOMALY_FIELDS))
        if anomaly is not None:
            notes["label_source"] = "episode:anomaly"
            if anomaly:
                notes["label_note"] = whole
                return onset_labels(T, 0), 0, "anomaly", notes
            return onset_labels(T, None), None, NOMINAL, notes
        success = _as_bool(_field(row, _SUCCESS_FIELDS))
        if success is None and NEXT_SUCCESS in frames:
            success = bool(np.asarray(frames[NEXT_SUCCESS]).astype(bool).any())
            notes["label_source"] = f"column:{NEXT_SUCCESS}"
        elif success is not None:
            notes["label_source"] = "episode:success"
        if success is False:
            notes["label_note"] = whole
            return onset_labels(T, 0), 0, "failure", notes
        if success is None:
            notes["label_source"] = "none"
        return onset_labels(T, None), None, NOMINAL, notes

    def build(
        self,
        row: Mapping[str, Any],
        frames: Mapping[str, np.ndarray],
        labels: np.ndarray,
        onset: int | None,
        failure: str,
        notes: Mapping[str, Any],
    ) -> Episode:
        idx = int(row["episode_index"])
        T = int(row["length"])
        eid = self.episode_id(row)
        task = self.task(row)
        fps = float(row.get(NS + "fps") or self.fps)
        where = f"{self.root}: episode {idx}"
        videos = self.videos(row)
        own_meta = row.get(NS + "meta")
        if own_meta is not None:
            try:
                meta: dict[str, Any] = json.loads(own_meta)
            except json.JSONDecodeError as exc:
                raise DatasetError(f"{where}: invalid {NS}meta JSON ({exc.msg})") from None
        else:
            meta = {
                "source": {
                    "format": "lerobot",
                    "codebase_version": self.version,
                    "dataset": str(self.root),
                    "episode_index": idx,
                },
                **notes,
            }
            lang = self._language(row)
            if lang is not None:
                meta["language_task"] = lang
            if self.info.get("robot_type"):
                meta["robot_type"] = self.info["robot_type"]
            for key, field in ((ACTION, "action_names"), (STATE, "proprio_names")):
                names_ = self.features.get(key, {}).get("names")
                if isinstance(names_, dict):
                    names_ = next(iter(names_.values()), None)
                if isinstance(names_, list):
                    meta[field] = [str(n) for n in names_]
        if videos:
            meta["videos"] = {
                k: {
                    "path": str(v.path),
                    "from_timestamp": v.from_timestamp,
                    "to_timestamp": v.to_timestamp,
                }
                for k, v in videos.items()
            }
        classes: Any = row.get(NS + "entity_classes")
        size: Any = row.get(NS + "image_size")
        if TRACKS in frames:
            flat = np.asarray(frames[TRACKS], dtype=np.float64)
            if flat.ndim != 2 or flat.shape[1] % 2:
                raise DatasetError(
                    f"{where}: {TRACKS!r} must hold 2C values per frame, got shape {flat.shape}"
                )
            C = flat.shape[1] // 2
            names = _entity_names(self.features, C)
            pos = flat.reshape(T, C, 2)
            if TRACKS_VALID in frames:
                valid = np.asarray(frames[TRACKS_VALID], dtype=bool).reshape(T, -1)
                if valid.shape[1] != C:
                    raise DatasetError(
                        f"{where}: {TRACKS_VALID!r} has {valid.shape[1]} values, {TRACKS!r} has {C} entities"
                    )
            else:
                valid = np.ones((T, C), bool)
            valid = np.logical_and(valid, np.isfinite(pos).all(-1))
            if size is None:
                size = _image_size(self.features)
            if size is None:
                raise DatasetError(
                    f"{self.root / 'meta' / 'info.json'}: cannot tell the image size the tracks "
                    f"refer to; add features[{TRACKS!r}]['info']['image_size'] = [H, W]"
                )
            if classes is None:
                info = self.features.get(TRACKS, {}).get("info") or {}
                classes = info.get("entity_classes") if isinstance(info, dict) else None
            tracks_source = "columns"
        else:
            tr = tracks_from_perception(
                TrackRequest(
                    dataset=self.root,
                    episode_index=idx,
                    episode_id=eid,
                    length=T,
                    fps=fps,
                    task=task,
                    videos=videos,
                )
            )
            names, pos = tuple(tr.entity_names), np.asarray(tr.positions, dtype=np.float64)
            C = len(names)
            valid = np.asarray(np.isfinite(pos).all(-1), dtype=bool)
            if tr.valid is not None:
                valid &= np.asarray(tr.valid, dtype=bool)
            size = size if size is not None else tr.image_size
            classes = classes if classes is not None else tr.entity_classes
            tracks_source = tr.source
        if own_meta is None:
            meta["tracks_source"] = tracks_source
        # Missing (non-finite) entries get the one causal fill rule; stored finite values are kept
        # (lossless round trip), and no detector reads a position at an invalid step anyway.
        pos = np.where(np.isfinite(pos), pos, forward_fill(pos, valid))
        world = None
        if WORLD in frames:
            w = np.asarray(frames[WORLD], dtype=np.float64)
            wnames = self.features.get(WORLD, {}).get("names")
            expect = [f"{n}.{a}" for n in names for a in "xyz"]
            if w.ndim == 2 and w.shape[1] == 3 * C and (wnames is None or list(wnames) == expect):
                world = w.reshape(T, C, 3)
        actions = np.asarray(frames[ACTION], dtype=np.float64) if ACTION in frames else None
        proprio = np.asarray(frames[STATE], dtype=np.float64) if STATE in frames else None
        seed = row.get(NS + "seed")
        benign = row.get(NS + "benign") or []
        try:
            return Episode(
                task=task,
                entity_names=names,
                entity_classes=np.arange(C) if classes is None else np.asarray(classes),
                positions=pos,
                valid=valid,
                labels=labels,
                image_size=tuple(size),  # type: ignore[arg-type]
                fps=fps,
                failure=failure,
                benign=tuple(benign),
                onset_step=onset,
                seed=None if seed is None else int(seed),
                episode_id=eid,
                meta=meta,
                world_positions=world,
                actions=None if actions is None else actions.reshape(T, -1),
                proprio=None if proprio is None else proprio.reshape(T, -1),
            )
        except EpisodeError as exc:
            raise DatasetError(f"{where}: {exc}") from None

    def pending(self, task: str | None = None) -> list[Pending]:
        """One :class:`Pending` per episode (of ``task`` only, if given)."""
        out = []
        unlabelled = 0
        for row in self.rows:
            if task is not None and self.task(row) != task:
                continue
            frames = self.frames(row)
            labels, onset, failure, notes = self.labels(row, frames)
            unlabelled += notes.get("label_source") == "none"
            if onset is not None and row.get(NS + "failure"):
                failure = failure_name(row[NS + "failure"], failure)
            split, pool = self.split(row)

            def build(
                row: Mapping[str, Any] = row,
                frames: Mapping[str, np.ndarray] = frames,
                labels: np.ndarray = labels,
                onset: int | None = onset,
                failure: str = failure,
                notes: Mapping[str, Any] = notes,
            ) -> Episode:
                return self.build(row, frames, labels, onset, failure, notes)

            out.append(Pending(self.episode_id(row), onset is not None, build, split, pool))
        if out and unlabelled == len(out) and self.root.name.endswith(("_anomaly", "_anomalies")):
            csv = botfails.label_csv_path(
                self.member.labels_dir or self.root.parent.parent / "labels" / self.root.name, 0
            )
            raise DatasetError(
                f"{self.root}: anomaly dataset without failure labels (looked for {csv}, a "
                f"per-frame {LABEL!r} column and per-episode failure fields)"
            )
        return out


def scan(path: Path, *, task: str | None = None) -> list[Pending]:
    """Every episode of a LeRobot dataset directory or of a BotFails root, splits unsettled.

    Args:
        path: A LeRobot v3.0/v2.x dataset directory, or a BotFails root.
        task: Keep only the datasets (BotFails) or episodes of this task.
    """
    path = Path(path)
    if botfails.is_root(path):
        sources = [_Source(m.path, m) for m in botfails.members(path)]
        tasks = sorted({m.task for m in botfails.members(path)})
        if task is not None:
            sources = [s for s in sources if s.member.task == task]
            if not sources:
                raise DatasetError(f"{path}: no BotFails dataset of task {task!r} (tasks: {tasks})")
        elif len(tasks) > 1:
            raise DatasetError(
                f"{path}: BotFails root holds tasks {tasks}; pick one with "
                f"'watchdog convert --task TASK' (or point at one dataset folder)"
            )
    else:
        if not path.is_dir():
            raise DatasetError(f"{path}: not a directory (a LeRobot dataset is a directory)")
        sources = [_Source(path)]
    out: list[Pending] = []
    for src in sources:
        out.extend(src.pending(None if botfails.is_root(path) else task))
    if not out:
        raise DatasetError(f"{path}: no episodes" + (f" of task {task!r}" if task else ""))
    return out


# ============================================================================ writing
def _stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot feature statistics of (N, D) values: min, max, mean, std, count, q01..q99."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    st = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        "count": np.array([len(x)]),
    }
    for q in _QUANTILES:
        st[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0)
    return st


def _aggregate(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combine per-episode statistics (exact mean/std; quantiles count-weighted, as LeRobot)."""
    n = np.array([float(p["count"][0]) for p in parts])
    w = (n / n.sum()).reshape(-1, *([1] * np.ndim(parts[0]["mean"])))
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
    out = {
        "min": np.min(np.stack([p["min"] for p in parts]), 0),
        "max": np.max(np.stack([p["max"] for p in parts]), 0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(n.sum())]),
    }
    for key in parts[0]:
        if key.startswith("q"):
            out[key] = (w * np.stack([p[key] for p in parts])).sum(0)
    return out


def _float_dtype(arrays: Sequence[np.ndarray]) -> str:
    """``"float32"`` when every value survives a float32 round trip exactly, else ``"float64"``."""
    for a in arrays:
        if not np.array_equal(a.astype(np.float32).astype(np.float64), a):
            return "float64"
    return "float32"


def video_refs(ep: Episode, video_root: Path | None = None) -> dict[str, VideoRef]:
    """The videos an episode's meta points to: ``meta["videos"]`` (camera -> path or
    ``{"path", "from_timestamp", "to_timestamp"}``) or ``meta["video"]`` (one path, camera
    ``main``). Keys become ``observation.images.<camera>``; relative paths are resolved against
    ``video_root``."""
    raw: dict[str, Any] = {}
    if isinstance(ep.meta.get("videos"), dict):
        raw.update(ep.meta["videos"])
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
    pa, pq = _arrow()
    dst = Path(dst)
    order = [(s, ep) for s in SPLITS for ep in splits.get(s, ())]
    if not order:
        raise DatasetError(f"{dst}: no episodes to write")
    _check_uniform(order, dst)
    first = order[0][1]
    names = first.entity_names
    C = len(names)
    fps = first.fps
    fps_info: int | float = int(fps) if float(fps).is_integer() else fps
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
        languages.setdefault(str(ep.meta.get("language_task") or ep.task), len(languages))

    # -- features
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
    sizes = {ep.image_size for _, ep in order}
    classes = {tuple(ep.entity_classes.tolist()) for _, ep in order}
    track_info: dict[str, Any] = {"unit": "pixel", "order": "x (column), y (row) per entity"}
    if len(sizes) == 1:
        track_info["image_size"] = list(next(iter(sizes)))
    if len(classes) == 1:
        track_info["entity_classes"] = list(next(iter(classes)))
    dtypes = {TRACKS_VALID: "bool", LABEL: "int64"}
    for key in (TRACKS, WORLD, STATE, ACTION):
        if key in arrays:
            dtypes[key] = _float_dtype(arrays[key])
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
        width = 1 if arrs[0].ndim == 1 else arrs[0].shape[1]
        features[key] = {
            "dtype": dtypes[key],
            "shape": [width],
            "names": feature_names[key],
            "fps": fps_info,
        }
    features[TRACKS]["info"] = track_info

    total = sum(ep.T for _, ep in order)
    summary: dict[str, Any] = {
        "path": str(dst),
        "episodes": len(order),
        "frames": total,
        "splits": {s: len(splits.get(s, ())) for s in SPLITS if splits.get(s)},
        "videos": video_keys,
    }
    with atomic_path(dst, overwrite=overwrite, directory=True) as tmp:
        # -- data files: whole episodes, about DATA_FILE_MB each
        row_bytes = 8 * sum(1 if a[0].ndim == 1 else a[0].shape[1] for a in arrays.values()) + 40
        per_file = max(1, DATA_FILE_MB * 2**20 // row_bytes)
        ep_rows: list[dict[str, Any]] = []
        stats_parts: dict[str, list[dict[str, np.ndarray]]] = {}
        file_no, batch_rows, start = 0, 0, 0
        batch: list[int] = []

        def flush(batch: list[int], file_no: int) -> None:
            cols: dict[str, Any] = {}
            for key, arrs in arrays.items():
                a = np.concatenate([arrs[i] for i in batch])
                if key == LABEL:
                    cols[key] = pa.array(a, type=pa.int64())
                    continue
                typ = (
                    pa.bool_()
                    if dtypes[key] == "bool"
                    else pa.from_numpy_dtype(np.dtype(dtypes[key]))
                )
                flat = pa.array(a.astype(dtypes[key]).reshape(-1), type=typ)
                cols[key] = pa.FixedSizeListArray.from_arrays(flat, a.shape[1])
            lengths = [order[i][1].T for i in batch]
            cols["timestamp"] = pa.array(
                np.concatenate([np.arange(n) / fps for n in lengths]).astype(np.float32)
            )
            cols["frame_index"] = pa.array(
                np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
            )
            cols["episode_index"] = pa.array(np.repeat(np.asarray(batch, dtype=np.int64), lengths))
            g0 = ep_rows[batch[0]]["dataset_from_index"]
            cols["index"] = pa.array(np.arange(g0, g0 + sum(lengths), dtype=np.int64))
            cols["task_index"] = pa.array(
                np.repeat(
                    np.asarray([ep_rows[i]["_task_index"] for i in batch], dtype=np.int64), lengths
                )
            )
            f = tmp / DATA_PATH.format(
                chunk_index=file_no // CHUNKS_SIZE, file_index=file_no % CHUNKS_SIZE
            )
            f.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.table(cols), f)

        for i, (split, ep) in enumerate(order):
            if batch and batch_rows + ep.T > per_file:
                flush(batch, file_no)
                file_no, batch, batch_rows = file_no + 1, [], 0
            lang = str(ep.meta.get("language_task") or ep.task)
            row: dict[str, Any] = {
                "episode_index": i,
                "tasks": [lang],
                "length": ep.T,
                "data/chunk_index": file_no // CHUNKS_SIZE,
                "data/file_index": file_no % CHUNKS_SIZE,
                "dataset_from_index": start,
                "dataset_to_index": start + ep.T,
                "_task_index": languages[lang],
            }
            ep_stats = {key: _stats(arrs[i]) for key, arrs in arrays.items()}
            ts = np.arange(ep.T) / fps
            ep_stats["timestamp"] = _stats(ts.astype(np.float32))
            ep_stats["frame_index"] = _stats(np.arange(ep.T))
            ep_stats["episode_index"] = _stats(np.full(ep.T, i))
            ep_stats["index"] = _stats(np.arange(start, start + ep.T))
            ep_stats["task_index"] = _stats(np.full(ep.T, languages[lang]))
            for key in video_keys:
                ref = refs[i][key]
                vf = tmp / VIDEO_PATH.format(
                    video_key=key, chunk_index=i // CHUNKS_SIZE, file_index=i % CHUNKS_SIZE
                )
                from watchdog.formats import _video

                vinfo = _video.export(ref, vf, ep.T, fps, ep.image_size)
                row[f"videos/{key}/chunk_index"] = i // CHUNKS_SIZE
                row[f"videos/{key}/file_index"] = i % CHUNKS_SIZE
                row[f"videos/{key}/from_timestamp"] = 0.0
                row[f"videos/{key}/to_timestamp"] = (
                    vinfo["frames"] / vinfo["fps"] if vinfo["fps"] > 0 else ep.T / fps
                )
                try:
                    ep_stats[key] = _video.frame_stats(vf)
                except DatasetError:  # a codec OpenCV cannot decode: no image statistics
                    pass
                if key not in features:
                    features[key] = {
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
            row["meta/episodes/chunk_index"] = 0
            row["meta/episodes/file_index"] = 0
            for key, st in ep_stats.items():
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
            for key, st in ep_stats.items():
                stats_parts.setdefault(key, []).append(st)
            ep_rows.append(row)
            batch.append(i)
            batch_rows += ep.T
            start += ep.T
        flush(batch, file_no)

        # -- metadata
        for r in ep_rows:
            r.pop("_task_index")
        _write_episode_table(
            pa, pq, ep_rows, tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        )
        _write_tasks(pa, pq, list(languages), tmp / "meta" / "tasks.parquet")
        for key in _INDEX_COLUMNS:
            dt = "float32" if key == "timestamp" else "int64"
            features[key] = {"dtype": dt, "shape": [1], "names": None, "fps": fps_info}
        stats = {
            k: {n: v.tolist() for n, v in _aggregate(p).items()} for k, p in stats_parts.items()
        }
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=4) + "\n")
        split_ranges, a = {}, 0
        for s in SPLITS:
            n = len(splits.get(s, ()))
            if n:
                split_ranges[s] = f"{a}:{a + n}"
            a += n
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": first.meta.get("robot_type"),
            "total_episodes": len(order),
            "total_frames": total,
            "total_tasks": len(languages),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": VIDEO_FILE_MB,
            "fps": fps_info,
            "splits": split_ranges,
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if video_keys else None,
            "features": features,
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    return summary


def _write_episode_table(pa: Any, pq: Any, rows: list[dict[str, Any]], f: Path) -> None:
    """The v3 episodes table; a key some rows lack (e.g. undecodable video stats) is null there."""
    keys: dict[str, Any] = {}
    for r in rows:
        for k, v in r.items():
            keys.setdefault(k, v)
    types: dict[str, Any] = {}
    for key, example in keys.items():
        if key in ("tasks", NS + "benign"):
            types[key] = pa.list_(pa.string())
        elif (key.startswith("videos/") and key.endswith("timestamp")) or key == NS + "fps":
            types[key] = pa.float64()
        elif key in (NS + "image_size", NS + "entity_classes"):
            types[key] = pa.list_(pa.int64())
        elif key.startswith("stats/"):
            t = pa.int64() if key.endswith("/count") else pa.float64()
            for _ in range(np.ndim(example)):
                t = pa.list_(t)
            types[key] = t
        elif key.startswith(NS) and key not in (NS + "onset_step", NS + "seed"):
            types[key] = pa.string()
        else:
            types[key] = pa.int64()
    cols = {k: pa.array([r.get(k) for r in rows], type=t) for k, t in types.items()}
    f.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), f)


def _write_tasks(pa: Any, pq: Any, tasks: list[str], f: Path) -> None:
    """``meta/tasks.parquet``: a ``task_index`` column indexed by the task strings (pandas index
    metadata included, so ``pd.read_parquet`` gives LeRobot's DataFrame)."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), type=pa.int64()),
            "task": pa.array(tasks, type=pa.string()),
        }
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    f.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, f)
