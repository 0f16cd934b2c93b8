"""The results format of a suite run: ``results.json`` plus ``scores.npz`` beside it.

``results.json`` (strict JSON; NaN is ``null``)::

    {
      "schema": "robot-watchdog/suite-results", "schema_version": 1,
      "suite": "v1-ci", "definition": {...the suite file...}, "definition_sha256": "...",
      "bootstrap": {"B": 1000, "seed": 0, "level": 0.95, "method": "percentile", ...},
      "machine": {"platform", "processor", "cpus", "python", "numpy", "torch"},
      "command": "watchdog suite run ...", "started_utc": "...", "seconds": 123.4,
      "detectors": ["tpc", "ae-recon:cpu"],
      "tasks": {
        "table_setting": {
          "data": "OUT/data/table_setting",
          "episodes": [{"episode_id", "mode", "failure", "benign", "onset_step", "T", "fps",
                        "sha256"}, ...],           # the test split, in file order
          "detectors": {
            "tpc": {"threshold": 1.23, "fit_seconds": 0.1, "score_seconds": 0.3,
                    "metrics": {"overall": {"aupr": {"value", "lo", "hi"}, "max_mcc": ...,
                                            "detection_rate": ..., "false_alarm_rate": ...},
                                "failure:drop": {...}, "benign:lighting": {...}, ...}}
          }
        }
      }
    }

``scores.npz`` (compressed) holds what a paired comparison recomputes every metric from, per
task ``T`` and detector ``D``: ``T/offsets`` (E + 1,) int64, ``T/labels`` (N,) uint8,
``T/onsets`` (E,) int64 (-1: none), ``T/score/D`` (N,) float64 step scores (episodes
concatenated in the order of ``episodes``), ``T/first_alarm/D`` (E,) int64 (the calibrated
first alarm, -1: none). Scores are kept in float64 so a reloaded run reproduces its metrics
exactly.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import NOMINAL, Episode
from watchdog.core.errors import DatasetError
from watchdog.evaluation.suite.bootstrap import EpisodeTable
from watchdog.io.atomic import atomic_write_bytes, atomic_write_json

RESULTS_SCHEMA = "robot-watchdog/suite-results"
RESULTS_VERSION = 1
RESULTS_FILE = "results.json"
SCORES_FILE = "scores.npz"


def episode_mode(ep: Episode) -> str:
    """The test mode an episode was generated under (the bootstrap stratum)."""
    if ep.failure != NOMINAL:
        return ep.failure
    return "+".join(ep.benign) if ep.benign else NOMINAL


def episode_rows(episodes: Sequence[Episode]) -> list[dict[str, Any]]:
    return [
        {
            "episode_id": ep.episode_id,
            "mode": episode_mode(ep),
            "failure": ep.failure,
            "benign": list(ep.benign),
            "onset_step": ep.onset_step,
            "T": ep.T,
            "fps": ep.fps,
            "sha256": ep.digest(),
        }
        for ep in episodes
    ]


def episode_arrays(episodes: Sequence[Episode]) -> dict[str, np.ndarray]:
    return {
        "offsets": np.r_[0, np.cumsum([ep.T for ep in episodes])].astype(np.int64),
        "labels": np.concatenate([ep.labels for ep in episodes]).astype(np.uint8),
        "onsets": np.array(
            [-1 if ep.onset_step is None else ep.onset_step for ep in episodes], np.int64
        ),
    }


def make_table(rows: Sequence[Mapping[str, Any]], arrays: Mapping[str, np.ndarray]) -> EpisodeTable:
    return EpisodeTable(
        modes=tuple(r["mode"] for r in rows),
        failures=tuple(r["failure"] for r in rows),
        benign=tuple(tuple(r["benign"]) for r in rows),
        onsets=np.asarray(arrays["onsets"], np.int64),
        offsets=np.asarray(arrays["offsets"], np.int64),
        labels=np.asarray(arrays["labels"]).astype(bool),
    )


def write_run(out: Path, results: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``scores.npz`` then ``results.json`` (each atomically; the JSON names a complete
    score file)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **dict(arrays))  # type: ignore[arg-type]
    atomic_write_bytes(out / SCORES_FILE, buf.getvalue())
    atomic_write_json(out / RESULTS_FILE, results)


class SuiteRun:
    """A loaded suite run: its results.json and the arrays of its scores.npz."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        f = p / RESULTS_FILE if p.is_dir() else p
        if not f.is_file():
            raise DatasetError(f"{p}: no suite {RESULTS_FILE} here")
        try:
            self.results: dict[str, Any] = json.loads(f.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{f}: not a JSON results file ({exc})") from None
        if not isinstance(self.results, dict) or self.results.get("schema") != RESULTS_SCHEMA:
            raise DatasetError(f"{f}: not a suite results file (schema {RESULTS_SCHEMA!r})")
        self.path = f
        #: Memo of derived arrays (bootstrap replicates per task, detector and spec).
        self.cache: dict[Any, Any] = {}
        npz = f.with_name(SCORES_FILE)
        try:
            with np.load(npz, allow_pickle=False) as z:
                self.arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{npz}: missing or unreadable score file ({exc})") from None

    @property
    def suite(self) -> str:
        return str(self.results["suite"])

    @property
    def tasks(self) -> list[str]:
        """Tasks in the suite's order (the JSON file itself is written with sorted keys)."""
        order = [t.get("task") for t in self.results.get("definition", {}).get("tasks", [])]
        have = list(self.results["tasks"])
        return [t for t in order if t in have] + [t for t in have if t not in order]

    def detectors(self, task: str) -> list[str]:
        """The task's detectors in the run's order."""
        have = list(self.results["tasks"][task]["detectors"])
        order = [d for d in self.results.get("detectors", []) if d in have]
        return order + [d for d in have if d not in order]

    def rows(self, task: str) -> list[dict[str, Any]]:
        return list(self.results["tasks"][task]["episodes"])

    def _array(self, key: str) -> np.ndarray:
        if key not in self.arrays:
            raise DatasetError(f"{self.path.with_name(SCORES_FILE)}: no array {key!r}")
        return self.arrays[key]

    def table(self, task: str) -> EpisodeTable:
        arrays = {k: self._array(f"{task}/{k}") for k in ("offsets", "labels", "onsets")}
        return make_table(self.rows(task), arrays)

    def scores(self, task: str, detector: str) -> np.ndarray:
        return np.asarray(self._array(f"{task}/score/{detector}"), np.float64)

    def first_alarm(self, task: str, detector: str) -> np.ndarray:
        return np.asarray(self._array(f"{task}/first_alarm/{detector}"), np.int64)

    def metrics(self, task: str, detector: str) -> dict[str, Any]:
        return dict(self.results["tasks"][task]["detectors"][detector]["metrics"])


def load_results(path: str | os.PathLike[str]) -> SuiteRun:
    """A suite run from its directory or its ``results.json``."""
    return SuiteRun(path)
