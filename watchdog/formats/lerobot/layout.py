"""The LeRobot layouts: paths, column names, ``meta/info.json`` and the v3 metadata tables.

Shared by the reader (:mod:`.read`, which also reads the v2.x paths) and the writer
(:mod:`.write`, v3.0 only). pyarrow is imported lazily (:func:`arrow`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError, NotAvailableError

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
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def arrow() -> Any:
    """``(pyarrow, pyarrow.parquet)``, or a one-line error naming the extra to install."""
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


# ============================================================================ v3 metadata files
def write_episode_table(pa: Any, pq: Any, rows: list[dict[str, Any]], f: Path) -> None:
    """The v3 episodes table; a key some rows lack (e.g. undecodable video stats) is null there."""
    keys: dict[str, Any] = {}
    for r in rows:
        for k, v in r.items():
            keys.setdefault(k, v)
    types = {key: _episode_column_type(pa, key, example) for key, example in keys.items()}
    cols = {k: pa.array([r.get(k) for r in rows], type=t) for k, t in types.items()}
    f.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), f)


def _episode_column_type(pa: Any, key: str, example: Any) -> Any:
    """The arrow type of one episodes-table column (``example``: its first value)."""
    if key in ("tasks", NS + "benign"):
        return pa.list_(pa.string())
    if (key.startswith("videos/") and key.endswith("timestamp")) or key == NS + "fps":
        return pa.float64()
    if key in (NS + "image_size", NS + "entity_classes"):
        return pa.list_(pa.int64())
    if key.startswith("stats/"):
        t = pa.int64() if key.endswith("/count") else pa.float64()
        for _ in range(np.ndim(example)):
            t = pa.list_(t)
        return t
    if key.startswith(NS) and key not in (NS + "onset_step", NS + "seed"):
        return pa.string()
    return pa.int64()


def write_tasks(pa: Any, pq: Any, tasks: list[str], f: Path) -> None:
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


def write_info(
    tmp: Path,
    *,
    robot_type: Any,
    episodes: int,
    frames: int,
    tasks: int,
    fps: int | float,
    splits: dict[str, str],
    has_videos: bool,
    features: dict[str, Any],
) -> None:
    """``meta/info.json`` of a v3.0 dataset (field order as LeRobot writes it)."""
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps,
        "splits": splits,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if has_videos else None,
        "features": features,
    }
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
