"""Read LeRobot v3.0 and v2.x (v2.0, v2.1) dataset directories, and BotFails roots (:func:`scan`).

One :class:`_Source` per dataset directory: its ``info.json``, episode rows and task strings;
per episode it reads the frames (:meth:`_Source.frames`), finds the labels
(:func:`.labels.episode_labels`) and builds the :class:`Episode` (:meth:`_Source.build`) once
the split is settled.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import Episode, EpisodeError, forward_fill
from watchdog.core.errors import DatasetError
from watchdog.formats import botfails
from watchdog.formats._common import SPLITS, Pending, canonical_split, failure_name
from watchdog.formats.lerobot.columns import entity_names, feature_names, image_size, to_numpy
from watchdog.formats.lerobot.labels import Labels, episode_labels
from watchdog.formats.lerobot.layout import (
    ACTION,
    CHUNKS_SIZE,
    DATA_PATH,
    INDEX_COLUMNS,
    LABEL,
    LABEL_COLUMNS,
    LEGACY_DATA_PATH,
    LEGACY_VIDEO_PATH,
    NEXT_SUCCESS,
    NS,
    STATE,
    TRACKS,
    TRACKS_VALID,
    VIDEO_PATH,
    WORLD,
    arrow,
    load_info,
)
from watchdog.formats.tracks import TrackRequest, VideoRef, tracks_from_perception


@dataclasses.dataclass(frozen=True)
class _Tracks:
    """One episode's entity tracks before the causal fill.

    Attributes:
        names: The C entity names.
        positions: (T, C, 2) pixel positions (non-finite where unobserved).
        valid: (T, C) whether each entity was observed (and its position finite).
        image_size: (H, W) the positions refer to.
        classes: (C,) entity classes, or None (then 0..C-1).
        source: Where the tracks came from (``columns`` or the perception pipeline's name).
    """

    names: tuple[str, ...]
    positions: np.ndarray
    valid: np.ndarray
    image_size: Any
    classes: Any
    source: str


def _video_meta(videos: Mapping[str, VideoRef]) -> dict[str, dict[str, Any]]:
    """``meta["videos"]``: camera key -> path and time range in its file."""
    return {
        k: {
            "path": str(v.path),
            "from_timestamp": v.from_timestamp,
            "to_timestamp": v.to_timestamp,
        }
        for k, v in videos.items()
    }


def _per_step(frames: Mapping[str, np.ndarray], key: str, T: int) -> np.ndarray | None:
    """(T, D) float64 values of a per-frame column (actions, proprioception), if present."""
    if key not in frames:
        return None
    return np.asarray(frames[key], dtype=np.float64).reshape(T, -1)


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
        _, pq = arrow()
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
            _, pq = arrow()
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
            _, pq = arrow()
            if not f.is_file():
                raise DatasetError(f"{f}: missing data file")
            wanted = {
                *INDEX_COLUMNS,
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
            cols = {c: to_numpy(t.column(c), c, f) for c in t.column_names}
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

    def labels(self, row: Mapping[str, Any], frames: Mapping[str, np.ndarray]) -> Labels:
        """(labels, onset_step, failure, notes) of one episode from the first source found
        (:func:`~watchdog.formats.lerobot.labels.episode_labels`)."""
        return episode_labels(row, frames, self.member.labels_dir, self.data_file(row), self.root)

    def build(
        self,
        row: Mapping[str, Any],
        frames: Mapping[str, np.ndarray],
        labels: np.ndarray,
        onset: int | None,
        failure: str,
        notes: Mapping[str, Any],
    ) -> Episode:
        """The Episode of ``row``: its meta, its tracks (the tracks columns, else the
        perception pipeline's, :func:`tracks_from_perception`), their causal fill, and the
        optional world positions, actions and proprioception."""
        idx = int(row["episode_index"])
        T = int(row["length"])
        eid = self.episode_id(row)
        task = self.task(row)
        fps = float(row.get(NS + "fps") or self.fps)
        where = f"{self.root}: episode {idx}"
        videos = self.videos(row)
        own_meta = row.get(NS + "meta")
        meta = self._meta(row, notes, where)
        if videos:
            meta["videos"] = _video_meta(videos)
        if TRACKS in frames:
            tracks = self._column_tracks(row, frames, T, where)
        else:
            tracks = self._perceived_tracks(row, T, eid, task, fps, videos)
        if own_meta is None:
            meta["tracks_source"] = tracks.source
        # Missing (non-finite) entries get the one causal fill rule; stored finite values are kept
        # (lossless round trip), and no detector reads a position at an invalid step anyway.
        pos = np.where(
            np.isfinite(tracks.positions),
            tracks.positions,
            forward_fill(tracks.positions, tracks.valid),
        )
        C = len(tracks.names)
        seed = row.get(NS + "seed")
        benign = row.get(NS + "benign") or []
        try:
            return Episode(
                task=task,
                entity_names=tracks.names,
                entity_classes=np.arange(C)
                if tracks.classes is None
                else np.asarray(tracks.classes),
                positions=pos,
                valid=tracks.valid,
                labels=labels,
                image_size=tuple(tracks.image_size),  # type: ignore[arg-type]
                fps=fps,
                failure=failure,
                benign=tuple(benign),
                onset_step=onset,
                seed=None if seed is None else int(seed),
                episode_id=eid,
                meta=meta,
                world_positions=self._world(frames, tracks.names, T),
                actions=_per_step(frames, ACTION, T),
                proprio=_per_step(frames, STATE, T),
            )
        except EpisodeError as exc:
            raise DatasetError(f"{where}: {exc}") from None

    def _meta(self, row: Mapping[str, Any], notes: Mapping[str, Any], where: str) -> dict[str, Any]:
        """The episode's meta: the one this project wrote (``watchdog/meta``), else its source,
        the label notes, language task, robot type and action / proprio names."""
        own_meta = row.get(NS + "meta")
        if own_meta is not None:
            try:
                meta: dict[str, Any] = json.loads(own_meta)
            except json.JSONDecodeError as exc:
                raise DatasetError(f"{where}: invalid {NS}meta JSON ({exc.msg})") from None
            return meta
        meta = {
            "source": {
                "format": "lerobot",
                "codebase_version": self.version,
                "dataset": str(self.root),
                "episode_index": int(row["episode_index"]),
            },
            **notes,
        }
        lang = self._language(row)
        if lang is not None:
            meta["language_task"] = lang
        if self.info.get("robot_type"):
            meta["robot_type"] = self.info["robot_type"]
        for key, name in ((ACTION, "action_names"), (STATE, "proprio_names")):
            listed = feature_names(self.features, key)
            if listed is not None:
                meta[name] = listed
        return meta

    def _column_tracks(
        self, row: Mapping[str, Any], frames: Mapping[str, np.ndarray], T: int, where: str
    ) -> _Tracks:
        """Tracks from the ``observation.tracks`` (and ``tracks_valid``) columns; the image size
        and classes from the episode row, else the tracks feature's info."""
        flat = np.asarray(frames[TRACKS], dtype=np.float64)
        if flat.ndim != 2 or flat.shape[1] % 2:
            raise DatasetError(
                f"{where}: {TRACKS!r} must hold 2C values per frame, got shape {flat.shape}"
            )
        C = flat.shape[1] // 2
        names = entity_names(self.features, C)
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
        size: Any = row.get(NS + "image_size")
        if size is None:
            size = image_size(self.features)
        if size is None:
            raise DatasetError(
                f"{self.root / 'meta' / 'info.json'}: cannot tell the image size the tracks "
                f"refer to; add features[{TRACKS!r}]['info']['image_size'] = [H, W]"
            )
        classes: Any = row.get(NS + "entity_classes")
        if classes is None:
            info = self.features.get(TRACKS, {}).get("info") or {}
            classes = info.get("entity_classes") if isinstance(info, dict) else None
        return _Tracks(names, pos, valid, size, classes, "columns")

    def _perceived_tracks(
        self,
        row: Mapping[str, Any],
        T: int,
        eid: str,
        task: str,
        fps: float,
        videos: Mapping[str, VideoRef],
    ) -> _Tracks:
        """Tracks from the perception pipeline run on the episode's videos (no tracks column)."""
        tr = tracks_from_perception(
            TrackRequest(
                dataset=self.root,
                episode_index=int(row["episode_index"]),
                episode_id=eid,
                length=T,
                fps=fps,
                task=task,
                videos=videos,
            )
        )
        names, pos = tuple(tr.entity_names), np.asarray(tr.positions, dtype=np.float64)
        valid = np.asarray(np.isfinite(pos).all(-1), dtype=bool)
        if tr.valid is not None:
            valid &= np.asarray(tr.valid, dtype=bool)
        size = row.get(NS + "image_size")
        classes = row.get(NS + "entity_classes")
        return _Tracks(
            names,
            pos,
            valid,
            size if size is not None else tr.image_size,
            classes if classes is not None else tr.entity_classes,
            tr.source,
        )

    def _world(
        self, frames: Mapping[str, np.ndarray], names: tuple[str, ...], T: int
    ) -> np.ndarray | None:
        """(T, C, 3) world positions, if the column is there and names the episode's entities."""
        if WORLD not in frames:
            return None
        C = len(names)
        w = np.asarray(frames[WORLD], dtype=np.float64)
        wnames = self.features.get(WORLD, {}).get("names")
        expect = [f"{n}.{a}" for n in names for a in "xyz"]
        if w.ndim == 2 and w.shape[1] == 3 * C and (wnames is None or list(wnames) == expect):
            return w.reshape(T, C, 3)
        return None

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
