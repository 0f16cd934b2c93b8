"""``watchdog benchmark``: generate if needed, fit each detector on train, calibrate on calib,
score test, and write results.{json,csv,md} plus plots.

Floors (``--min-aupr``, ``--min-mcc``) make it a detector regression test: the command exits
with code 3 when any detector's overall step AUPR or max-MCC falls below them.
"""

from __future__ import annotations

import csv
import io
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.calibration.conformal import calibration_peaks
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.detectors.registry import make_detector
from watchdog.evaluation import plots
from watchdog.evaluation.localisation import confusion_plots, localisation_table
from watchdog.evaluation.pipeline import (
    ALPHA_GRID,
    DEFAULT_BANDS,
    DEFAULT_PERSIST,
    REFERENCE_FOLDS,
    alpha_sweep,
    calibrate,
    check_rule,
    evaluate,
    evaluate_at,
    jsonable,
    recommended_calibration_size,
    reference_traces,
    save_calibration,
    score_all,
    write_scores,
)
from watchdog.evaluation.tables import (
    COLUMNS,
    Column,
    cell,
    legend,
    operating_table,
    overall_table,
    per_mode_table,
    point_label,
)
from watchdog.evaluation.video import annotate
from watchdog.formats import load_episodes
from watchdog.io.atomic import atomic_path, atomic_write_bytes, atomic_write_json
from watchdog.io.video import read_frames, write_video

EXIT_BELOW_FLOOR = 3

_BANDS_NOTE = (
    "Bands: *max* is the paper's flat threshold on each episode's maximum score (B.4); "
    "*progress* standardises each step by a nominal location and scale over time since start, "
    "estimated on the training split's out-of-fold scores (never the calibration split), and "
    "k > 1 alarms only after k consecutive steps above the band. Each rule is calibrated on "
    "the per-episode maximum of its own statistic, so the nominal false-alarm bound α holds "
    "for every row (watchdog/calibration/conformal.py)."
)


def parse_detector(spec: str) -> tuple[str, str | None]:
    """``name`` or ``name:preset``."""
    name, _, preset = spec.partition(":")
    return name, preset or None


#: What fills a missing dataset directory, called with ``generate_dataset``'s keyword arguments
#: (``task``, ``out``, ``seed``, ``n_train``, ``n_calib``, ``n_test_per_mode``, ``video``,
#: ``workers``, ``resume``, ``progress``, ...). The CLI passes
#: :func:`failure_injectors.generate.generate_dataset`: the library never imports the simulator
#: (``pyproject.toml``, import-linter contracts).
DatasetGenerator = Callable[..., Any]


def _ensure_data(
    task: str,
    data: Path | None,
    out: Path,
    seed: int,
    sizes: dict[str, int],
    video: bool,
    workers: int,
    generate: DatasetGenerator | None,
) -> Path:
    data_dir = Path(data) if data is not None else out / "data"
    if (data_dir / "train.h5").is_file():
        return data_dir
    if data is not None and data_dir.exists():
        raise DatasetError(f"{data_dir}: no train.h5 here; pass an existing dataset or omit --data")
    if generate is None:
        raise DatasetError(
            f"{data_dir}: no dataset here and no generator given; pass data= an existing dataset "
            "or generate=failure_injectors.generate.generate_dataset"
        )
    generate(
        task=task,
        out=data_dir,
        seed=seed,
        n_train=sizes["train"],
        n_calib=sizes["calib"],
        n_test_per_mode=sizes["test_per_mode"],
        video=video,
        workers=workers,
        resume=True,
        progress=True,
    )
    return data_dir


def _stem(detector: str) -> str:
    """File name of a row's model and scores: ``name:preset`` -> ``name-preset``."""
    return detector.replace(":", "-")


def _points(bands: Sequence[str], persist: Sequence[int]) -> list[tuple[str, int]]:
    return [(b, int(k)) for b in bands for k in persist]


def _fit_eval(
    spec: str,
    train: list[Episode],
    calib: list[Episode],
    test: list[Episode],
    alpha: float,
    models: Path | None,
    model_seed: int | None = None,
    points: Sequence[tuple[str, int]] = (("max", 1),),
    persist_window: int | None = None,
    n_folds: int = REFERENCE_FOLDS,
    run_options: Mapping[str, Any] | None = None,
):
    """Fit ``spec`` once, score calib and test once, and evaluate every operating point.

    Returns ``(detector, calibrators, records, test scores)``, one calibrator and record per
    point; the first point's record carries the localisation block and is the row of the
    per-detector tables. Reference traces for ``band="progress"`` are the training split's
    out-of-fold scores (:func:`watchdog.evaluation.pipeline.reference_traces`), computed once.
    """
    name, preset = parse_detector(spec)
    det = make_detector(name, preset=preset)
    if model_seed is not None and "seed" in det.get_params():
        det.set_params(seed=model_seed)
    if run_options and getattr(det, "trains_on_device", False):  # device, precision
        det.set_params(**run_options)
    t0 = time.perf_counter()
    det.fit(train)
    fit_s = time.perf_counter() - t0
    s_cal = score_all(det, calib, "calibrate")
    t0 = time.perf_counter()
    s_test = score_all(det, test, f"evaluate {spec}")
    score_s = time.perf_counter() - t0
    reference, source, ref_s = None, None, 0.0
    if any(band == "progress" for band, _ in points):
        t0 = time.perf_counter()
        reference, source = reference_traces(det, train, n_folds, calibration=calib)
        ref_s = time.perf_counter() - t0
    cals, records = [], []
    for i, (band, k) in enumerate(points):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # an inf threshold is in the JSON
            cal = calibrate(
                det,
                calib,
                alpha,
                band=band,
                persist=k,
                persist_window=persist_window,
                reference=reference if band == "progress" else None,
                scores=s_cal,
            )
        if i == 0:  # the primary point: the full evaluate record (localisation included)
            record, _ = evaluate(det, cal, test, s_test)
        else:
            record = {"detector": det.name, "task": det.task_, **evaluate_at(cal, test, s_test)}
        record["fit_seconds"] = fit_s
        record["score_seconds"] = score_s
        record["reference_seconds"] = ref_s if band == "progress" else None
        record["reference"] = source if band == "progress" else None
        record["preset"] = preset
        record["model_seed"] = det.get_params().get("seed")
        if preset is not None:  # keep rows (and model/score files) of two presets apart
            record["detector"] = f"{name}:{preset}"
        cals.append(cal)
        records.append(record)
    if models is not None:
        model_dir = models / _stem(records[0]["detector"])
        det.save(model_dir)
        for i, (cal, rec) in enumerate(zip(cals, records, strict=True)):
            file = "calibration.json" if i == 0 else f"calibration-{cal.band}-k{cal.persist}.json"
            save_calibration(model_dir, cal, rec["reference"], name=file)
    return det, cals, records, s_test


#: Episode-block keys the CSV carries beyond the table columns.
_CSV_EXTRA = ("miss_rate", "p90_delay_s", "n_failure", "n_nominal", "n_benign")


def _csv_cell(block: dict[str, Any], group: str, key: str) -> Any:
    return cell(block, Column("", group, key, ""))


def _csv_rows(records: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    keys = [(c.group, c.key) for c in COLUMNS] + [("episode", k) for k in _CSV_EXTRA]
    w.writerow(["detector", "group", "mode", *(k for _, k in keys)])
    for r in records:
        blocks = [("overall", "all", r)]
        blocks += [("failure", m, b) for m, b in r["per_failure"].items()]
        blocks += [("benign", m, b) for m, b in r.get("per_benign", {}).items()]
        for group, mode, b in blocks:
            w.writerow([r["detector"], group, mode, *(_csv_cell(b, g, k) for g, k in keys)])
    return buf.getvalue()


def run_benchmark(
    task: str,
    out: Path,
    detectors: Sequence[str],
    *,
    data: Path | None = None,
    alpha: float = 0.1,
    seed: int = 0,
    sizes: dict[str, int] | None = None,
    train_sizes: Sequence[int] | None = None,
    draws: int = 5,
    video: bool = False,
    workers: int = 1,
    model_seed: int | None = None,
    bands: Sequence[str] = DEFAULT_BANDS,
    persist: Sequence[int] = DEFAULT_PERSIST,
    persist_window: int | None = None,
    alphas: Sequence[float] = ALPHA_GRID,
    n_folds: int = REFERENCE_FOLDS,
    generate: DatasetGenerator | None = None,
    run_options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the study and write its files into ``out``; returns the results.json content.

    ``data`` is an existing dataset; without it the dataset is ``out/data``, made by
    ``generate`` (:data:`DatasetGenerator`) when it is not there yet.

    ``seed`` seeds the generated dataset; ``model_seed`` (when given) replaces the ``seed``
    of every detector that has one, so runs that differ only in it are the repeated seeds of
    the paper's tables (``watchdog ablation`` pools them).

    Each detector is fitted and scored once and evaluated at every operating point
    ``band × persist`` (calibration is cheap, scores are not recomputed). The first point
    (default: the paper's ``max``, k = 1) gives the per-detector rows of ``results`` (and the
    traces, videos, localisation and floors); every point is a row of ``operating_points``,
    with its α sweep (``alpha_sweep``) and where its calibration maxima came from
    (``calibration_peaks``). A generated dataset's calibration split defaults to
    :func:`~watchdog.evaluation.pipeline.recommended_calibration_size` (at least 30) for ``alpha``.

    ``run_options`` (``device``, ``precision``) are set on the detectors that train on a
    device (the torch detectors, ``trains_on_device``) before every fit, the few-shot and
    out-of-fold refits included (those clone the detector); the results do not record them.
    """
    points = _check_points(detectors, alpha, bands, persist, persist_window)
    sizes = {
        "train": 100,
        "calib": max(30, recommended_calibration_size(alpha)),
        "test_per_mode": 10,
        **{k: v for k, v in (sizes or {}).items() if v is not None},
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = _ensure_data(task, data, out, seed, sizes, video, workers, generate)
    train, calib, test = _load_splits(data_dir, task)
    study = _Study(run_options)
    for spec in detectors:
        study.add(
            spec, train, calib, test, alpha, out, model_seed, points, persist_window, n_folds,
            alphas,
        )  # fmt: skip
    results: dict[str, Any] = {
        "task": task,
        "seed": seed,
        "model_seed": model_seed,
        "alpha": alpha,
        "data": str(data_dir),
        "sizes": _sizes_block(train, calib, test),
        "results": study.records,
        "bands": list(bands),
        "persist": [int(k) for k in persist],
        "persist_window": persist_window,
        "operating_points": study.op_records,
        "alpha_sweep": study.sweeps,
        "calibration_peaks": study.peaks,
    }
    if train_sizes:
        results["few_shot"] = _few_shot(
            detectors, train, calib, test, alpha, seed, train_sizes, draws, model_seed,
            run_options,
        )  # fmt: skip
    results = jsonable(results)
    _write_tables(out, results, task, alpha, seed, bands, persist, persist_window)
    _write_figures(out, results, test, study, alpha, bool(train_sizes))
    return results


def _check_points(
    detectors: Sequence[str],
    alpha: float,
    bands: Sequence[str],
    persist: Sequence[int],
    persist_window: int | None,
) -> list[tuple[str, int]]:
    """The operating points ``band × persist``, each rule checked (one line for a bad rule,
    before any data is generated)."""
    if not detectors:
        raise ConfigError("--detectors is empty")
    points = _points(bands, persist)
    if not points:
        raise ConfigError("--bands and --persist must each name at least one value")
    for band, k in points:
        check_rule(alpha, band, k, persist_window)
    return points


def _load_splits(data_dir: Path, task: str) -> tuple[list[Episode], list[Episode], list[Episode]]:
    """The train, calib and test splits of ``data_dir``, checked to be of ``task``."""
    train, calib, test = (load_episodes(data_dir, s) for s in ("train", "calib", "test"))
    if train[0].task != task:
        raise DatasetError(f"{data_dir}: holds task {train[0].task!r}, not {task!r}")
    return train, calib, test


class _Study:
    """What the detectors' runs gather: their rows, scores and fitted models, every operating
    point's record, α sweep and calibration peaks, and the primary rule's statistic W."""

    def __init__(self, run_options: Mapping[str, Any] | None = None) -> None:
        self.run_options = run_options  # device, precision of the torch detectors' fits
        self.records: list[dict[str, Any]] = []  # the primary point's row per detector
        self.op_records: list[dict[str, Any]] = []  # every operating point's row
        self.all_scores: dict[str, list[np.ndarray]] = {}
        self.fitted: dict[str, Any] = {}
        self.statistics: dict[str, list[np.ndarray]] = {}  # the primary rule's W per test episode
        self.sweeps: dict[str, dict[str, Any]] = {}
        self.peaks: dict[str, dict[str, Any]] = {}

    def add(
        self,
        spec: str,
        train: list[Episode],
        calib: list[Episode],
        test: list[Episode],
        alpha: float,
        out: Path,
        model_seed: int | None,
        points: Sequence[tuple[str, int]],
        persist_window: int | None,
        n_folds: int,
        alphas: Sequence[float],
    ) -> None:
        """Fit, score and evaluate one detector (:func:`_fit_eval`, model saved under
        ``out/models``), sweep α and collect the calibration peaks at every point, and write
        its test scores and primary-rule alarms (``out/scores``)."""
        det, cals, recs, scores = _fit_eval(
            spec, train, calib, test, alpha, out / "models", model_seed, points,
            persist_window, n_folds, self.run_options,
        )  # fmt: skip
        record = recs[0]
        name = record["detector"]
        self.fitted[name] = det
        self.records.append(record)
        self.op_records += recs
        self.all_scores[name] = scores
        for cal, rec in zip(cals, recs, strict=True):
            key = point_label(rec)
            self.sweeps.setdefault(rec["detector"], {})[key] = alpha_sweep(
                cal, test, scores, alphas
            )
            self.peaks.setdefault(rec["detector"], {})[key] = {
                "threshold": rec["threshold"],
                "band": cal.band,
                "persist": int(cal.persist),
                "episodes": calibration_peaks(cal, calib),
            }
        stats = [cals[0].statistic(sc, ep.fps) for ep, sc in zip(test, scores, strict=True)]
        self.statistics[name] = stats
        write_scores(
            out / "scores" / f"{_stem(name)}.npz",
            test,
            scores,
            np.inf if record["threshold"] is None else record["threshold"],
            [w > cals[0].threshold_ for w in stats],  # = alarms(cals[0], ...), W already known
        )


def _sizes_block(
    train: Sequence[Episode], calib: Sequence[Episode], test: Sequence[Episode]
) -> dict[str, Any]:
    """``results["sizes"]``: episodes per split and test episodes per failure mode / variation."""
    modes = sorted({ep.failure for ep in test} | {b for ep in test for b in ep.benign})
    return {
        "train": len(train),
        "calib": len(calib),
        "test": len(test),
        "test_per_mode": {
            m: sum(ep.failure == m or (m in ep.benign) for ep in test) for m in modes
        },
    }


def _write_tables(
    out: Path,
    results: dict[str, Any],
    task: str,
    alpha: float,
    seed: int,
    bands: Sequence[str],
    persist: Sequence[int],
    persist_window: int | None,
) -> None:
    """``results.json``, ``results.csv`` and ``results.md``."""
    atomic_write_json(out / "results.json", results)
    atomic_write_bytes(out / "results.csv", _csv_rows(results["results"]).encode())
    k0 = int(persist[0])
    primary = f"band {bands[0]}, k={k0}" + (
        f" of the last {persist_window}" if persist_window not in (None, k0) else ""
    )
    md = [
        f"# Benchmark: {task}",
        "",
        f"alpha={alpha}, seed={seed}, sizes={results['sizes']}",
        "",
        f"## Overall (step level at the threshold; episode outcomes, false alarms, delay; {primary})",
        "",
        overall_table(results["results"]),
        "",
        f"## Per failure mode and benign variation ({primary})",
        "",
        per_mode_table(results["results"]),
        "",
        "## Failure localisation (top entity at the first alarm; end effector unranked)",
        "",
        localisation_table(results["results"]),
        "",
        "## Operating points (band, persistence k): episode detection per failure mode, "
        "false alarms per benign variation",
        "",
        operating_table(results["operating_points"]),
        "",
        "Columns (episode rates are fractions; definitions in watchdog/evaluation/metrics.py):",
        "",
        legend(),
        "",
        _BANDS_NOTE,
        "",
    ]
    atomic_write_bytes(out / "results.md", "\n".join(md).encode())


def _write_figures(
    out: Path,
    results: dict[str, Any],
    test: list[Episode],
    study: _Study,
    alpha: float,
    few_shot: bool,
) -> None:
    """Localisation confusions, PR curves, bars, outcomes and traces, calibration maxima, α
    sweep, the annotated videos and (with ``few_shot``) the few-shot curve."""
    confusion_plots(out / "localisation", results["results"])
    _plots(out, results["results"], test, study.all_scores, alpha, study.statistics)
    plots.calibration_maxima(out / "calibration_maxima.png", results["calibration_peaks"])
    plots.alpha_sweep(out / "alpha_sweep.png", results["alpha_sweep"], alpha)
    _videos(out, results["results"], test, study.statistics, study.fitted)
    if few_shot:
        plots.few_shot_curve(
            out / "few_shot.png",
            {k: {int(s): v for s, v in d.items()} for k, d in results["few_shot"].items()},
        )


def _few_shot(
    detectors, train, calib, test, alpha, seed, train_sizes, draws, model_seed, run_options=None
) -> dict[str, dict[int, list[float]]]:
    rng = np.random.default_rng([seed, 8])
    curve: dict[str, dict[int, list[float]]] = {}
    for n in train_sizes:
        if not 1 <= n <= len(train):
            raise ConfigError(f"--train-sizes: {n} is outside [1, {len(train)}] training episodes")
    for spec in detectors:
        for n in train_sizes:
            for _ in range(draws):
                sub = [train[i] for i in sorted(rng.choice(len(train), size=n, replace=False))]
                _, _, recs, _ = _fit_eval(
                    spec, sub, calib, test, alpha, None, model_seed, run_options=run_options
                )
                curve.setdefault(recs[0]["detector"], {}).setdefault(n, []).append(
                    recs[0]["step"]["max_mcc"]
                )
    return curve


def _plots(
    out: Path,
    records: list[dict[str, Any]],
    test: list[Episode],
    all_scores: dict[str, list[np.ndarray]],
    alpha: float,
    statistics: dict[str, list[np.ndarray]] | None = None,
) -> None:
    """PR curves, bars and outcomes from the scores; traces of the best detector show its
    primary rule's statistic (the score itself for band max, k = 1) against η."""
    labels = np.concatenate([ep.labels for ep in test])
    curves = {r["detector"]: (labels, np.concatenate(all_scores[r["detector"]])) for r in records}
    aupr = {r["detector"]: r["step"]["aupr"] or 0.0 for r in records}
    plots.pr_curves(out / "pr_curves.png", curves, aupr)
    plots.metric_bars(out / "metrics_bars.png", records)
    plots.episode_outcomes(out / "episode_outcomes.png", records, alpha)
    best = max(records, key=lambda r: r["step"]["aupr"] or 0.0)
    thr = best["threshold"] if best["threshold"] is not None else np.inf
    traces = out / "traces"
    traces.mkdir(exist_ok=True)
    shown: set[str] = set()
    for i, ep in enumerate(test):
        key = (
            ep.failure if ep.is_failure else ("benign:" + ep.benign[0] if ep.benign else "nominal")
        )
        if key in shown:
            continue
        shown.add(key)
        plots.score_trace(
            traces / f"{key.replace(':', '_')}.png",
            ep,
            (statistics or all_scores)[best["detector"]][i],
            thr,
            point_label(best),
            "failure score" if point_label(best) == best["detector"] else "statistic W",
        )


def _videos(
    out: Path,
    records: list[dict[str, Any]],
    test: list[Episode],
    all_scores: dict[str, list[np.ndarray]],
    fitted: dict[str, Any],
) -> None:
    """One annotated mp4 per failure mode (and benign variation) for the best detector."""
    best = max(records, key=lambda r: r["step"]["aupr"] or 0.0)
    name = best["detector"]
    thr = best["threshold"] if best["threshold"] is not None else np.inf
    det = fitted[name]
    done: set[str] = set()
    for i, ep in enumerate(test):
        key = (
            ep.failure if ep.is_failure else ("benign_" + ep.benign[0] if ep.benign else "nominal")
        )
        src = ep.video_path()
        if key in done or src is None:
            continue
        done.add(key)
        ent = (
            det.entity_scores(ep) / thr
            if det.can_attribute()
            and np.isfinite(thr)
            and (best.get("band", "max"), best.get("persist", 1)) == ("max", 1)  # score scale
            else None
        )
        frames = annotate(read_frames(src), ep, all_scores[name][i], thr, ent)
        write_video(out / "videos" / f"{key}.mp4", frames, fps=ep.fps)
        import matplotlib.image as mpimg

        mid = (
            frames[len(frames) - 1]
            if ep.onset_step is None
            else frames[min(len(frames) - 1, ep.onset_step + int(ep.fps))]
        )
        with atomic_path(out / "videos" / f"{key}.png") as tmp:
            mpimg.imsave(tmp, mid)
