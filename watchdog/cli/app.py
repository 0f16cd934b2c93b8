"""The ``watchdog`` command line.

Every command has ``--help``. Bad input exits non-zero with one line and never a traceback:
a bad argument (unknown flag, missing or ill-typed value) prints
``watchdog CMD: error: ... (see 'watchdog CMD --help')`` and exits 2; bad data, parameters or
model files print ``watchdog: error: ...`` naming the input and exit 1. Subcommands whose
capability is not in this build answer "not available yet" with exit code 2. Only a bug (an
exception that is not a :class:`~watchdog.core.errors.WatchdogError` or an OS error) tracebacks.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from watchdog.calibration.conformal import BANDS
from watchdog.core.errors import ConfigError, WatchdogError
from watchdog.core.params import (
    ArgumentParser,
    count,
    finite_float,
    int_list,
    json_object,
    positive_int,
    probability,
)
from watchdog.evaluation.pipeline import DEFAULT_BANDS, DEFAULT_PERSIST

EXIT_ERROR = 1
EXIT_NOT_AVAILABLE = 2


class _NotAvailable(WatchdogError):
    pass


def _folds(text: str) -> int:
    v = positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"expected an integer >= 2, got {text!r}")
    return int(v)


def _bands(text: str) -> list[str]:
    items = _csv(text)
    bad = [b for b in items if b not in BANDS]
    if not items or bad:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated bands from {', '.join(BANDS)}, got {text!r}"
        )
    return list(dict.fromkeys(items))


def _persist_list(text: str) -> list[int]:
    return list(dict.fromkeys(int(x) for x in int_list(text).split(",") if x.strip()))


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def _need(module: str, feature: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise _NotAvailable(f"{feature} is not available yet in this build")


# ----------------------------------------------------------------------------- commands
def cmd_generate(a: argparse.Namespace) -> int:
    _need("failure_injectors.generate", "watchdog generate")
    from failure_injectors.generate import generate_dataset

    summary = generate_dataset(
        task=a.task,
        out=Path(a.out),
        seed=a.seed,
        n_train=a.train,
        n_calib=a.calib,
        n_test_per_mode=a.test_per_mode,
        failures=None if a.failures is None else _csv(a.failures),
        benign=None if a.benign is None else _csv(a.benign),
        video=a.video,
        perception=a.perception,
        workers=a.workers,
        executor=a.executor,
        resume=a.resume,
        overwrite=a.overwrite,
        progress=True,
    )
    print(json.dumps(summary, indent=2))
    return 0


def cmd_info(a: argparse.Namespace) -> int:
    from watchdog.io.dataset import SPLITS, EpisodeFile, is_native

    p = Path(a.path)
    if p.exists() and not is_native(p):
        from watchdog.formats import info_manifest

        return _print_manifest(info_manifest(p), a.json)
    files = (
        [(s, p / f"{s}.h5") for s in SPLITS if (p / f"{s}.h5").is_file()]
        if p.is_dir()
        else [(p.stem, p)]
    )
    if p.is_dir() and not files:
        raise WatchdogError(f"{p}: no train.h5, calib.h5 or test.h5 in this directory")
    manifest: dict[str, Any] = {"path": str(p), "splits": {}}
    for split, f in files:
        with EpisodeFile(f) as ef:
            manifest["splits"][split] = {
                "file": str(f),
                "task": ef.task,
                "entity_names": list(ef.entity_names),
                "n_episodes": len(ef),
                "meta": ef.meta,
                "episodes": [ep.summary() for ep in ef],
            }
    return _print_manifest(manifest, a.json)


def _print_manifest(manifest: dict[str, Any], as_json: bool) -> int:
    if as_json:
        print(json.dumps(manifest, indent=2))
        return 0
    for split, info in manifest["splits"].items():
        where = f" ({info['file']})" if "file" in info else ""
        print(
            f"{split}: {info['n_episodes']} episodes of {info['task']} {info['entity_names']}{where}"
        )
        for r in info["episodes"]:
            onset = "-" if r["onset_step"] is None else r["onset_step"]
            benign = ",".join(r["benign"]) or "-"
            print(
                f"  {r['episode_id']:<28} {r['failure']:<16} benign={benign:<14} onset={onset:<5} "
                f"T={r['T']:<5} fps={r['fps']:g} seed={r['seed']} {r['sha256'][:12]}"
            )
    return 0


def cmd_fit(a: argparse.Namespace) -> int:
    from watchdog.detectors.registry import build_detector
    from watchdog.formats import load_episodes

    det = build_detector(a.detector, a.params, preset=a.preset, where=f"--params for {a.detector}")
    _check_model_out(Path(a.out))
    train = load_episodes(a.data, "train")
    bad = [ep.episode_id for ep in train if ep.is_failure]
    if bad:
        raise ConfigError(f"{a.data}: training episodes must be nominal; failures found: {bad[:3]}")
    det.fit(train)
    det.save(a.out)
    print(f"fitted {a.detector} on {len(train)} episodes -> {a.out}")
    return 0


def _check_model_out(out: Path) -> None:
    """Refuse an ``--out`` that a saved model would replace but is not one (a dataset, ...)."""
    if out.exists() and not (
        (out / "detector.json").is_file() or (out.is_dir() and not any(out.iterdir()))
    ):
        raise ConfigError(
            f"{out}: exists and is not a saved model directory; not replacing it "
            "(choose another --out)"
        )


def cmd_calibrate(a: argparse.Namespace) -> int:
    from watchdog.evaluation.pipeline import (
        calibrate,
        check_rule,
        load_model,
        reference_traces,
        save_calibration,
    )
    from watchdog.formats import load_episodes

    check_rule(a.alpha, a.band, a.persist, a.persist_window)  # before any data is read
    det, _ = load_model(a.model)
    calib = load_episodes(a.data, "calib")
    reference, source = None, None
    if a.band == "progress":
        ref_eps = load_episodes(a.reference_data or a.data, "train")
        reference, source = reference_traces(det, ref_eps, a.folds, calibration=calib)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = calibrate(
            det,
            calib,
            a.alpha,
            band=a.band,
            persist=a.persist,
            persist_window=a.persist_window,
            reference=reference,
        )
    for w in caught:
        print(f"watchdog: warning: {w.message}", file=sys.stderr)
    if cal.rank_ == cal.n_:  # η is the largest maximum: one nominal spike sets it
        from watchdog.evaluation.pipeline import recommended_calibration_size

        print(
            f"watchdog: warning: with n={cal.n_} at alpha={cal.alpha} the threshold is the "
            f"largest calibration maximum; {recommended_calibration_size(cal.alpha)} or more "
            "calibration episodes leave 2 maxima above it (README: choosing alpha)",
            file=sys.stderr,
        )
    save_calibration(a.model, cal, reference=source)
    rule = f"band={cal.band} persist={cal.persist} of {cal.effective_window}"
    print(
        f"calibrated {det.name}: alpha={cal.alpha} {rule} n={cal.n_} threshold={cal.threshold_:.6g}"
        + (f" (reference: {source})" if source else "")
    )
    return 0


def cmd_evaluate(a: argparse.Namespace) -> int:
    from watchdog.evaluation.pipeline import alarms, evaluate, jsonable, load_model, write_scores
    from watchdog.evaluation.tables import overall_table, per_mode_table, point_label
    from watchdog.formats import load_episodes
    from watchdog.io.atomic import atomic_write_json

    det, cal = load_model(a.model)
    if cal is None:
        raise ConfigError(
            f"{a.model}: model is not calibrated; run 'watchdog calibrate --model {a.model}' first"
        )
    test = load_episodes(a.data, "test")
    record, scores = evaluate(det, cal, test)
    if a.json:
        atomic_write_json(Path(a.json), jsonable(record))
    if a.scores:
        write_scores(a.scores, test, scores, cal.threshold_, alarms(cal, test, scores))
    print(overall_table([record], label=point_label))
    print()
    print(per_mode_table([record], label=point_label))
    return 0


def _delegate(module: str, feature: str) -> Callable[[argparse.Namespace], int]:
    def run(a: argparse.Namespace) -> int:
        _need(module, feature)
        mod = importlib.import_module(module)
        return int(mod.main(a))

    return run


# Subcommands that parse their own arguments (argparse's REMAINDER would refuse a leading
# option such as ``convert --from lerobot ...``, so main() hands them argv untouched).
DELEGATED: dict[str, tuple[str, str]] = {
    "report": ("watchdog.evaluation.report", "static HTML report of a benchmark"),
    "ablation": (
        "watchdog.evaluation.ablation",
        "pool benchmark runs over seeds into the paper's Table 3",
    ),
    "track": (
        "watchdog.cli.track",
        "track entities in a video, or compare a tracker with ground truth",
    ),
    "monitor": ("watchdog.cli.monitor", "live sim rollout with online alarms and safe-stop"),
    "convert": (
        "watchdog.formats.convert",
        "convert between dataset formats (native, lerobot, robomimic)",
    ),
    "suite": (
        "watchdog.cli.suite",
        "versioned benchmark suites: run, regression gate, leaderboard",
    ),
    "policy": ("watchdog.cli.policy", "train / evaluate a behaviour-cloning policy (sim loop)"),
}


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(  # its subparsers share the class: one-line argument errors
        prog="watchdog", description="Object-centric failure detection for robot manipulation."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="generate a simulated nominal + failure dataset")
    g.add_argument("--task", required=True, help="table_setting or conveyor_sorting")
    g.add_argument("--out", required=True, help="output dataset directory")
    g.add_argument("--seed", type=count, default=0)
    g.add_argument("--train", type=count, default=100, help="nominal training episodes")
    g.add_argument("--calib", type=count, default=30, help="nominal calibration episodes")
    g.add_argument(
        "--test-per-mode",
        type=count,
        default=10,
        help="test episodes per mode (nominal, each benign, each failure)",
    )
    g.add_argument(
        "--failures",
        default=None,
        help="comma-separated failure modes (default: all of the task's)",
    )
    g.add_argument(
        "--benign", default=None, help="comma-separated benign variations (default: all)"
    )
    g.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="render and write mp4s",
    )
    g.add_argument(
        "--perception",
        choices=("projection", "mask"),
        default=None,
        help="positions from camera projection or mask centroids (default: mask with --video)",
    )
    g.add_argument("--workers", type=positive_int, default=1)
    g.add_argument("--executor", choices=("process", "ray"), default="process")
    g.add_argument(
        "--resume", action="store_true", help="keep completed episodes of an interrupted run"
    )
    g.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    g.set_defaults(func=cmd_generate)

    i = sub.add_parser(
        "info", help="manifest of a dataset (per episode: id, failure, onset, T, digest)"
    )
    i.add_argument("path")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_info)

    f = sub.add_parser("fit", help="fit a detector on nominal training episodes")
    f.add_argument("--detector", required=True)
    f.add_argument("--data", required=True, help="dataset directory (uses train.h5) or a file")
    f.add_argument("--out", required=True, help="model directory to write")
    f.add_argument("--preset", default=None)
    f.add_argument(
        "--params",
        type=json_object,
        default=None,
        help="JSON object of hyperparameters, e.g. '{\"decay\": 0.9}' (checked against the "
        "detector's constructor)",
    )
    f.set_defaults(func=cmd_fit)

    c = sub.add_parser(
        "calibrate",
        help="conformal threshold from nominal calibration episodes (band, persistence)",
        description="Fit the conformal threshold on calib.h5. --band max is the paper's flat "
        "threshold on the per-episode maximum (B.4); --band progress standardises each step by "
        "a nominal band over time since start, estimated on the training split's out-of-fold "
        "scores (never the calibration split, so the false-alarm bound stays exact); --persist K "
        "alarms only after K steps above the band (K of the last --persist-window N).",
    )
    c.add_argument("--model", required=True)
    c.add_argument("--data", required=True, help="dataset directory (uses calib.h5) or a file")
    c.add_argument("--alpha", type=probability, default=0.05)
    c.add_argument("--band", choices=BANDS, default="max", help="max (B.4) or progress")
    c.add_argument("--persist", type=positive_int, default=1, help="steps above the band (k)")
    c.add_argument(
        "--persist-window",
        type=positive_int,
        default=None,
        help="n >= k: alarm when k of the last n steps are above the band (default n = k)",
    )
    c.add_argument(
        "--reference-data",
        default=None,
        help="band=progress: nominal episodes behind the band (its train split; default: "
        "--data's train.h5); must not overlap the calibration episodes",
    )
    c.add_argument(
        "--folds",
        type=_folds,
        default=3,
        help="band=progress: K of the out-of-fold reference scores (K refits; a fusion "
        "model reuses its stored out-of-fold traces)",
    )
    c.set_defaults(func=cmd_calibrate)

    e = sub.add_parser("evaluate", help="score test episodes and report step/episode metrics")
    e.add_argument("--model", required=True)
    e.add_argument("--data", required=True, help="dataset directory (uses test.h5) or a file")
    e.add_argument("--json", default=None, help="write the evaluate record here")
    e.add_argument("--scores", default=None, help="write per-step scores (.npz) here")
    e.set_defaults(func=cmd_evaluate)

    b = sub.add_parser("benchmark", help="generate, fit, calibrate and evaluate several detectors")
    b.add_argument("--task", required=True)
    b.add_argument("--data", default=None)
    b.add_argument("--detectors", required=True)
    b.add_argument("--out", required=True)
    b.add_argument(
        "--alpha",
        type=probability,
        default=0.1,
        help="episode false-alarm rate (default 0.1: with the default calibration size the "
        "threshold is the 3rd largest calibration maximum, not the largest)",
    )
    b.add_argument(
        "--bands",
        type=_bands,
        default=list(DEFAULT_BANDS),
        help="comma-separated calibration bands, each evaluated without rescoring "
        f"(default {','.join(DEFAULT_BANDS)}; the first band and persistence give the "
        "per-detector tables)",
    )
    b.add_argument(
        "--persist",
        type=_persist_list,
        default=list(DEFAULT_PERSIST),
        help="comma-separated k: steps above the band an alarm needs "
        f"(default {','.join(map(str, DEFAULT_PERSIST))}); every band x k is a row",
    )
    b.add_argument(
        "--persist-window",
        type=positive_int,
        default=None,
        help="n >= every k: k of the last n steps (default n = k, consecutive)",
    )
    b.add_argument(
        "--folds",
        type=_folds,
        default=3,
        help="band progress: K of the out-of-fold reference scores (K extra fits per "
        "detector; a fusion reuses its stored out-of-fold traces)",
    )
    b.add_argument("--seed", type=count, default=0, help="dataset seed (when it is generated)")
    b.add_argument(
        "--model-seed",
        type=count,
        default=None,
        help="seed of the learned detectors (their default when omitted); one run per seed "
        "feeds 'watchdog ablation'",
    )
    b.add_argument("--min-aupr", type=finite_float, default=None)
    b.add_argument("--min-mcc", type=finite_float, default=None)
    b.add_argument(
        "--train-sizes",
        type=int_list,
        default=None,
        help="e.g. 5,10,25,50,100: few-shot curve (Fig. 8)",
    )
    b.add_argument(
        "--train", type=count, default=100, help="sizes used when the dataset is generated"
    )
    b.add_argument(
        "--calib",
        type=count,
        default=None,
        help="calibration episodes when generated (default: max(30, the size at which α's "
        "threshold leaves 2 calibration maxima above it), 30 at α = 0.1, 59 at α = 0.05)",
    )
    b.add_argument("--test-per-mode", type=count, default=10)
    b.add_argument("--video", action=argparse.BooleanOptionalAction, default=False)
    b.add_argument("--workers", type=positive_int, default=1)
    b.set_defaults(func=_delegate("watchdog.cli.benchmark", "watchdog benchmark"))

    for name, (module, helptext) in DELEGATED.items():
        s = sub.add_parser(name, help=helptext, add_help=False)
        s.add_argument("args", nargs=argparse.REMAINDER)
        s.set_defaults(func=_delegate(module, f"watchdog {name}"))
    return p


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The namespace of ``argv``; delegated subcommands get theirs untouched in ``args``.

    A bad command line prints one line and raises SystemExit(2), as argparse does.
    """
    argv = list(argv)
    if argv and argv[0] in DELEGATED:
        module, _ = DELEGATED[argv[0]]
        return argparse.Namespace(
            command=argv[0], args=argv[1:], func=_delegate(module, f"watchdog {argv[0]}")
        )
    return build_parser().parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; return its exit status (errors print one line on stderr)."""
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return int(a.func(a))
    except _NotAvailable as exc:
        print(f"watchdog: {exc}", file=sys.stderr)
        return EXIT_NOT_AVAILABLE
    except WatchdogError as exc:
        print(f"watchdog: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:
        print(f"watchdog: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("watchdog: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
