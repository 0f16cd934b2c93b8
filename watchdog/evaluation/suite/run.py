"""Run a suite: generate its pinned data, check the digests, fit, calibrate, score, bootstrap.

Each task's dataset is generated into ``OUT/data/<task>`` (``generate_dataset`` with
``resume``: a complete dataset of the same settings is reused), then every split is loaded and
each episode's content digest is compared with the suite's committed digests *before any
detector sees it* (:func:`~watchdog.evaluation.suite.definition.check_split`). Per detector: fit on train,
conformal calibration on calib (the suite's α, band and persistence), score test, first alarms
from the calibrator, then the metrics and their bootstrap intervals
(:mod:`watchdog.evaluation.suite.bootstrap`). Output: :mod:`watchdog.evaluation.suite.results`.

Determinism: datasets are seeded by the suite; every detector with a ``seed`` gets the suite's
``model_seed``; torch runs on one intra-op thread while a suite fits and scores (restored
afterwards), so a rerun on the same machine reproduces every score bit for bit and a gate
against one's own baseline passes trivially.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.calibration.conformal import ConformalCalibrator
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.detectors.base import Detector
from watchdog.detectors.registry import make_detector
from watchdog.evaluation.benchmark import DatasetGenerator, parse_detector
from watchdog.evaluation.pipeline import jsonable, score_all
from watchdog.evaluation.suite.bootstrap import metric_reps, resample_counts, summarise
from watchdog.evaluation.suite.definition import (
    Suite,
    TaskSpec,
    check_split,
    digests_of,
    read_digests,
    save_digests,
)
from watchdog.evaluation.suite.results import (
    RESULTS_SCHEMA,
    RESULTS_VERSION,
    SCORES_FILE,
    episode_arrays,
    episode_rows,
    make_table,
    write_run,
)
from watchdog.formats import load_episodes
from watchdog.io.dataset import SPLITS

#: A detector of a run: a registered spec (``name`` or ``name:preset``), or a label with an
#: unfitted detector instance (a user's test of an unregistered detector).
DetectorSpec = str | tuple[str, Detector]


def machine() -> dict[str, Any]:
    """What the run ran on (for the leaderboard's provenance line)."""
    cpu = platform.processor() or ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": cpu,
        "cpus": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    if "torch" in sys.modules:
        info["torch"] = sys.modules["torch"].__version__
    return info


@contextlib.contextmanager
def _one_torch_thread() -> Iterator[None]:
    """torch on one intra-op thread (restored afterwards): scores independent of the core count."""
    try:
        import torch
    except ImportError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _data(
    spec: TaskSpec, out: Path, workers: int, progress: bool, generate: DatasetGenerator | None
) -> Path:
    """The task's dataset directory ``out/data/<task>``, made (or resumed) by ``generate``."""
    data_dir = out / "data" / spec.task
    if generate is None:
        if not (data_dir / "train.h5").is_file():
            raise DatasetError(
                f"{data_dir}: no dataset here and no generator given; pass "
                "generate=failure_injectors.generate.generate_dataset"
            )
        return data_dir
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calib-size note for α=0.05 only
        generate(
            out=data_dir, workers=workers, resume=True, progress=progress, **spec.generate_kwargs()
        )
    return data_dir


def _make(spec: DetectorSpec, model_seed: int | None) -> tuple[str, Detector]:
    if isinstance(spec, tuple):
        label, det = spec
        det = det.clone()
    else:
        name, preset = parse_detector(spec)
        label, det = spec, make_detector(name, preset=preset)
    if model_seed is not None and "seed" in det.get_params():
        det.set_params(seed=model_seed)
    return label, det


def _score_detector(
    suite: Suite, spec: DetectorSpec, splits: dict[str, list[Any]]
) -> tuple[str, dict[str, Any], np.ndarray, np.ndarray]:
    """(label, record, (N,) test scores, (E,) first alarms) of one detector on one task."""
    label, det = _make(spec, suite.model_seed)
    t0 = time.perf_counter()
    det.fit(splits["train"])
    fit_s = time.perf_counter() - t0
    cal = ConformalCalibrator(suite.alpha, band=suite.band, persist=suite.persist)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # an inf threshold is reported as null
        cal.fit(score_all(det, splits["calib"]))
    t0 = time.perf_counter()
    scores = score_all(det, splits["test"])
    score_s = time.perf_counter() - t0
    first = [cal.first_alarm(s, ep.fps) for s, ep in zip(scores, splits["test"], strict=True)]
    record = {
        "threshold": float(cal.threshold_),
        "fit_seconds": fit_s,
        "score_seconds": score_s,
        "params": {k: v for k, v in det.get_params().items() if _plain(v)},
    }
    fa = np.array([-1 if f is None else int(f) for f in first], np.int64)
    return label, record, np.concatenate(scores).astype(np.float64), fa


def _plain(v: Any) -> bool:
    return v is None or isinstance(v, str | int | float | bool)


def load_task_data(
    suite: Suite,
    spec: TaskSpec,
    out: Path,
    workers: int = 1,
    progress: bool = False,
    generate: DatasetGenerator | None = None,
) -> dict[str, list[Any]]:
    """Generate (or reuse) one task's data and return its checked splits.

    ``generate`` makes a missing dataset (:data:`~watchdog.evaluation.benchmark.DatasetGenerator`);
    without it the data must already be under ``out/data/<task>``.

    Raises:
        DigestMismatchError: An episode differs from the committed digests.
    """
    pinned = read_digests(suite)
    if spec.task not in pinned:
        raise DatasetError(f"{suite.digests_path}: no digests for task {spec.task}")
    data_dir = _data(spec, out, workers, progress, generate)
    splits = {s: load_episodes(data_dir, s) for s in SPLITS}
    for s in SPLITS:
        check_split(suite, spec.task, s, splits[s], pinned[spec.task].get(s, {}))
    return splits


def run_suite(
    suite: Suite,
    out: str | os.PathLike[str],
    detectors: Sequence[DetectorSpec] | None = None,
    *,
    workers: int = 1,
    progress: bool = False,
    command: str | None = None,
    generate: DatasetGenerator | None = None,
) -> dict[str, Any]:
    """Run ``suite`` into ``out`` and return the results.json content (module docstring).

    Args:
        suite: A loaded suite (:func:`~watchdog.evaluation.suite.definition.load_suite`).
        out: Output directory (data under ``out/data``; results.json and scores.npz).
        detectors: Detectors to run (default: the suite's). Specs are ``name[:preset]``, or
            ``(label, unfitted detector)``.
        workers: Generation workers.
        progress: Progress bars on stderr.
        command: The command line, recorded for the leaderboard.
        generate: Makes each task's dataset when it is missing (the CLI passes
            :func:`failure_injectors.generate.generate_dataset`); without it the data must
            already be under ``out/data``.
    """
    started = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    t_start = time.perf_counter()
    specs = list(suite.detectors if detectors is None else detectors)
    if not specs:
        raise ConfigError(f"suite {suite.name}: no detectors to run")
    labels = [s if isinstance(s, str) else s[0] for s in specs]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"suite {suite.name}: a detector is listed twice ({labels})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    tasks: dict[str, Any] = {}
    for spec in suite.tasks:
        splits = load_task_data(suite, spec, out, workers, progress, generate)
        rows = episode_rows(splits["test"])
        ep_arrays = episode_arrays(splits["test"])
        arrays |= {f"{spec.task}/{k}": v for k, v in ep_arrays.items()}
        table = make_table(rows, ep_arrays)
        counts = resample_counts(table.modes, suite.bootstrap, spec.task)
        ones = np.ones((1, table.n), np.int64)
        dets: dict[str, Any] = {}
        with _one_torch_thread():
            for d in specs:
                label, record, scores, first = _score_detector(suite, d, splits)
                point = metric_reps(table, scores, first, ones)
                reps = metric_reps(table, scores, first, counts)
                record["metrics"] = summarise(point, reps, suite.bootstrap.level)
                dets[label] = record
                arrays[f"{spec.task}/score/{label}"] = scores
                arrays[f"{spec.task}/first_alarm/{label}"] = first
                if progress:
                    aupr = record["metrics"]["overall"]["aupr"]["value"]
                    print(f"suite {suite.name}: {spec.task} {label}: AUPR {aupr}", file=sys.stderr)
        tasks[spec.task] = {
            "data": str(out / "data" / spec.task),
            "episodes": rows,
            "detectors": dets,
        }
    results = jsonable(
        {
            "schema": RESULTS_SCHEMA,
            "schema_version": RESULTS_VERSION,
            "suite": suite.name,
            "definition": dict(suite.raw),
            "definition_sha256": suite.sha256,
            "bootstrap": suite.bootstrap.to_json(),
            "alpha": suite.alpha,
            "band": suite.band,
            "persist": suite.persist,
            "machine": machine(),
            "command": command,
            "started_utc": started,
            "seconds": time.perf_counter() - t_start,
            "detectors": labels,
            "scores": SCORES_FILE,
            "tasks": tasks,
        }
    )
    write_run(out, results, arrays)
    return results


def write_digests(
    suite: Suite,
    out: str | os.PathLike[str],
    *,
    workers: int = 1,
    progress: bool = False,
    generate: DatasetGenerator | None = None,
) -> Path:
    """Generate the suite's data into ``out/data`` and (re)write its committed digests file
    from the episodes' content; returns the file's path (``watchdog suite digests NAME``)."""
    tasks = {}
    for spec in suite.tasks:
        data_dir = _data(spec, Path(out), workers, progress, generate)
        tasks[spec.task] = {s: digests_of(load_episodes(data_dir, s)) for s in SPLITS}
    return save_digests(suite, tasks)
