#!/usr/bin/env python
"""Natural vs injected failures: does a detector ranking on injected failures predict the one
on natural failures? (issue #19 item 6)

Every detector is fitted on the same nominal expert demonstrations (``DATA``'s train split) and
calibrated on the same calibration split (``DATA``'s calib, the project's conformal calibrator,
band ``max``, k = 1, at ``--alpha``). Two test sets share their negatives:

* **injected**: ``DATA``'s test split (each failure mode injected into the scripted expert, the
  nominal and benign test episodes);
* **natural**: the policy's rollouts of ``NATURAL`` (``watchdog policy generate``: each one
  labelled by the event rules of :mod:`sim_tasks.envs.natural`, a success is a negative) plus
  ``DATA``'s negative test episodes (nominal and benign expert episodes).

For each detector and set: step AUPR and max-MCC (pooled over steps), and at the calibrated
threshold the episode detection rate and false-alarm rate. Then the Spearman rank correlation
(scipy.stats.spearmanr) of the detectors' step AUPR and detection rates on the two sets, with
its p-value. With ``--policy P`` (a flow policy, the one behind ``NATURAL``) STAC, Sentinel's
action-consistency score (:mod:`sim_tasks.policies.stac`), is scored too, calibrated by the same
calibrator on the same calibration episodes; it is listed with the others, and left out of the
correlation (on injected episodes no policy acts, so it measures something else there).

    python scripts/natural_vs_injected.py --data D --natural N [N2 ...] [--policy P]
        [--detectors tpc,tpc-time,...] [--alpha 0.05] [--train-limit N] [--out results.json]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from watchdog.core.episode import Episode
from watchdog.core.errors import WatchdogError
from watchdog.detectors.registry import make_detector
from watchdog.evaluation.benchmark import parse_detector
from watchdog.evaluation.pipeline import calibrate, evaluate_at, score_all
from watchdog.formats import load_episodes
from watchdog.io.atomic import atomic_write_json
from watchdog.io.dataset import load_split

DETECTORS = "tpc,tpc-time,tpc:scene,soft-dtw,ae-recon:cpu,logpzo:cpu,lopo:cpu"
METRICS = ("aupr", "max_mcc", "detection_rate", "false_alarm_rate")


def _row(record: dict[str, Any]) -> dict[str, float]:
    st, ep = record["step"], record["episode"]
    return {
        "aupr": st["aupr"],
        "max_mcc": st["max_mcc"],
        "detection_rate": ep["detection_rate"],
        "false_alarm_rate": ep["false_alarm_rate"],
        "early_alarm_rate": ep["early_alarm_rate"],  # of the failure episodes: before onset
        "negative_false_alarm_rate": _negative_far(ep),
        "median_delay_s": ep["median_delay_s"],
        "per_mode": {
            m: {"aupr": b["step"]["aupr"], "detection_rate": b["episode"]["detection_rate"]}
            for m, b in record["per_failure"].items()
        },
    }


def _negative_far(ep: dict[str, Any]) -> float:
    """Alarms on the episodes without failure (nominal and benign), pooled."""
    n = ep["n_nominal"] + ep["n_benign"]
    k = (
        ep["nominal_false_alarm_rate"] * ep["n_nominal"]
        + ep["benign_false_alarm_rate"] * ep["n_benign"]
    )
    return float(k / n) if n else float("nan")


def _evaluate(scorer: Any, calib: list[Episode], sets: dict[str, list[Episode]], alpha: float):
    """Calibrate ``scorer`` (anything with ``score(ep)``) and evaluate it on every set."""
    s_cal = score_all(scorer, calib)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # an infinite threshold is reported
        cal = calibrate(scorer, calib, alpha, scores=s_cal)  # type: ignore[arg-type]
    out: dict[str, Any] = {"threshold": float(cal.threshold_)}
    cache: dict[int, np.ndarray] = {}  # shared negatives are scored once
    for name, eps in sets.items():
        scores = []
        for ep in eps:
            if id(ep) not in cache:
                cache[id(ep)] = scorer.score(ep)
            scores.append(cache[id(ep)])
        out[name] = _row(evaluate_at(cal, eps, scores))
    return out


def _sets(data: Path, natural: Sequence[Path]) -> tuple[list, list, dict[str, list[Episode]]]:
    train, calib, test = (load_episodes(data, s) for s in ("train", "calib", "test"))
    negatives = [ep for ep in test if ep.onset_step is None]
    rollouts = [ep for d in natural for ep in load_split(Path(d) / "test.h5")]
    tasks = {ep.task for ep in (*train, *rollouts)}
    if len(tasks) != 1:
        raise WatchdogError(f"the datasets mix tasks: {sorted(tasks)}")
    return train, calib, {"injected": list(test), "natural": rollouts + negatives}


def _stac(policy_dir: Path, train: list[Episode], k: int, seed: int) -> Any:
    from sim_tasks.policies import BCPolicy
    from sim_tasks.policies.stac import STAC

    return STAC(BCPolicy.load(policy_dir), n_samples=k, seed=seed).fit(train[:10])


def _positive_fraction(episodes: Sequence[Episode]) -> float:
    """The fraction of failure steps: a random score's step AUPR."""
    y = np.concatenate([np.asarray(ep.labels) for ep in episodes])
    return float(y.mean())


def _spearman(results: dict[str, Any], names: list[str], metric: str) -> dict[str, Any]:
    a = [results[n]["injected"][metric] for n in names]
    b = [results[n]["natural"][metric] for n in names]
    ok = [i for i in range(len(names)) if np.isfinite(a[i]) and np.isfinite(b[i])]
    if len(ok) < 3:
        return {"rho": float("nan"), "p": float("nan"), "n": len(ok)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a constant column: rho is undefined (nan), said so
        r = spearmanr([a[i] for i in ok], [b[i] for i in ok])
    return {"rho": float(r.statistic), "p": float(r.pvalue), "n": len(ok)}


def _table(results: dict[str, Any], which: str) -> str:
    head = (
        "| detector | step AUPR | step max-MCC | detection rate | early alarms | "
        "false-alarm rate | FAR on negatives | η |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        row = r[which]
        lines.append(
            f"| {name} | {row['aupr']:.3f} | {row['max_mcc']:.3f} | "
            f"{row['detection_rate']:.3f} | {row['early_alarm_rate']:.3f} | "
            f"{row['false_alarm_rate']:.3f} | {row['negative_false_alarm_rate']:.3f} | "
            f"{r['threshold']:.3g} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="injected dataset (train/calib/test)")
    ap.add_argument("--natural", type=Path, nargs="+", required=True, help="policy generate dirs")
    ap.add_argument("--policy", type=Path, default=None, help="flow policy: add STAC")
    ap.add_argument("--detectors", default=DETECTORS)
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--stac-samples", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0, help="detector and STAC seed")
    ap.add_argument(
        "--train-limit", type=int, default=None,
        help="fit every detector on the first N train episodes (tpc-time's fit is O(N^2))",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    try:
        return _run(a)
    except WatchdogError as exc:
        print(f"natural_vs_injected: {exc}", file=sys.stderr)
        return 1


def _run(a: argparse.Namespace) -> int:
    train, calib, sets = _sets(a.data, a.natural)
    if a.train_limit is not None:
        train = train[: a.train_limit]
    pos = {k: Counter(ep.failure for ep in v if ep.onset_step is not None) for k, v in sets.items()}
    print(f"train {len(train)}, calib {len(calib)}; test sets: "
          + "; ".join(f"{k}: {len(v)} episodes, failures {dict(pos[k])}" for k, v in sets.items()),
          file=sys.stderr)  # fmt: skip
    chance = {k: _positive_fraction(v) for k, v in sets.items()}
    results: dict[str, Any] = {}
    names = [s for s in a.detectors.split(",") if s]
    for spec in names:
        name, preset = parse_detector(spec)
        det = make_detector(name, preset=preset)
        if "seed" in det.get_params():
            det.set_params(seed=a.seed)
        t0 = time.perf_counter()
        det.fit(train)
        fit_s = time.perf_counter() - t0
        results[spec] = _evaluate(det, calib, sets, a.alpha) | {"fit_seconds": fit_s}
        print(f"{spec}: fit {fit_s:.1f} s, AUPR injected "
              f"{results[spec]['injected']['aupr']:.3f} natural "
              f"{results[spec]['natural']['aupr']:.3f}", file=sys.stderr)  # fmt: skip
    if a.policy is not None:
        t0 = time.perf_counter()
        stac = _stac(a.policy, train, a.stac_samples, a.seed)
        results["stac"] = _evaluate(stac, calib, sets, a.alpha) | {
            "fit_seconds": time.perf_counter() - t0
        }
    corr = {m: _spearman(results, names, m) for m in ("aupr", "detection_rate", "max_mcc")}
    for k in sets:
        print(f"## {k.capitalize()} failures (step AUPR of chance: {chance[k]:.3f})\n")
        print(_table(results, k) + "\n")
    print("## Rank correlation (Spearman, detectors without STAC)\n")
    for m, c in corr.items():
        print(f"- {m}: rho = {c['rho']:.3f}, p = {c['p']:.3g} (n = {c['n']})")
    if a.out is not None:
        atomic_write_json(
            a.out,
            {
                "data": str(a.data),
                "natural": [str(p) for p in a.natural],
                "policy": None if a.policy is None else str(a.policy),
                "alpha": a.alpha,
                "train_episodes": len(train),
                "sizes": {k: len(v) for k, v in sets.items()},
                "positive_step_fraction": chance,
                "failures": {k: dict(v) for k, v in pos.items()},
                "results": results,
                "spearman": corr,
            },
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
