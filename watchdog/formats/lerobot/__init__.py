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

Modules: :mod:`.layout` (paths, column names, ``info.json`` and the v3 metadata tables),
:mod:`.read` (:func:`scan`; columns in :mod:`.columns`, labels in :mod:`.labels`),
:mod:`.write` (:func:`write`) and :mod:`.stats` (feature statistics).
"""

from watchdog.formats.lerobot.layout import (
    ACTION,
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILE_MB,
    DATA_PATH,
    EPISODES_PATH,
    IMAGE_PREFIX,
    LABEL,
    LABEL_COLUMNS,
    LEGACY_DATA_PATH,
    LEGACY_VIDEO_PATH,
    NEXT_SUCCESS,
    NS,
    READABLE_VERSIONS,
    STATE,
    TRACKS,
    TRACKS_VALID,
    VIDEO_FILE_MB,
    VIDEO_PATH,
    WORLD,
    is_lerobot_dir,
    load_info,
)
from watchdog.formats.lerobot.read import scan
from watchdog.formats.lerobot.write import video_refs, write

__all__ = [
    "ACTION",
    "CHUNKS_SIZE",
    "CODEBASE_VERSION",
    "DATA_FILE_MB",
    "DATA_PATH",
    "EPISODES_PATH",
    "IMAGE_PREFIX",
    "LABEL",
    "LABEL_COLUMNS",
    "LEGACY_DATA_PATH",
    "LEGACY_VIDEO_PATH",
    "NEXT_SUCCESS",
    "NS",
    "READABLE_VERSIONS",
    "STATE",
    "TRACKS",
    "TRACKS_VALID",
    "VIDEO_FILE_MB",
    "VIDEO_PATH",
    "WORLD",
    "is_lerobot_dir",
    "load_info",
    "scan",
    "video_refs",
    "write",
]
