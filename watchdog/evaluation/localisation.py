"""Failure localisation: does the entity ranking at the first alarm name the injected entity?

Issue #22, item 3. The object-centric detectors attribute their score to entities
(``entity_scores(episode) -> (T, C)``); the simulator records which entities each injection
acts on (``meta["injection"]["affected"]``, :attr:`Episode.affected`). None of the peers
(FAIL-Detect, Sentinel, FIDeL) reports this: they give one score per step.

Definitions, per failure episode with first alarm step ``a`` (from the calibrated decisions)
and affected entities ``A`` (one or two names):

- the episode is **scored** when it is *detected* (``a`` at or after the onset, as in
  :mod:`watchdog.evaluation.metrics`) and ``A`` is not empty. Early (``a`` before the onset) and missed
  (no alarm) episodes are excluded, and so are failure episodes without affected entities
  (foreign datasets, or a prefix), which are counted as ``n_no_affected``;
- the **ranking** orders the entities by ``entity_scores[a]``, highest first (entities in
  ``exclude`` are left out of it);
- **top-k hit**: the first ``k`` ranked entities hold ``min(k, |A|)`` affected entities. So
  ``top1`` hits when the top entity is affected, and for the two-entity modes (``swap``,
  ``order_violation``) ``top2`` hits only when *both* affected entities are the top two. The
  lenient reading (one of the two in the top two) would mean nothing: with three entities in
  conveyor sorting (two items and the gripper) any two include an item, so chance is 1.0; the
  strict one has chance 1/3 there and 1/10 with table setting's five entities. For one
  affected entity ``top2`` is "affected among the top two" (so top1 <= top2); for two, a top-2
  hit implies a top-1 hit (so top2 <= top1);
- **localised**: the top-``|A|`` hit, i.e. top1 for the one-entity modes and top2 for the
  two-entity ones: the measure the issue's goal is stated in.

Ties in attribution are broken *against* the affected entities (then by entity index): an
entity tied with an affected one is ranked above it. A tie thus never earns a hit, and an
uninformative attribution (the same score for every entity) localises nothing, instead of
scoring whatever the entity order happens to favour. :func:`rank_entities` without ground
truth (the monitor's alarm ranking) breaks ties by entity index only.

Rates over no episode are NaN (``null`` in JSON), as in :mod:`watchdog.evaluation.metrics`.

The **confusion matrix** (per task; rows: affected entity, columns: predicted top entity)
adds one unit per scored episode: on a top-1 hit at (top, top); on a miss split equally over
the affected entities' rows in the top entity's column. Its trace is the number of top-1
hits and its total the number of scored episodes.
"""

from __future__ import annotations

import dataclasses
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.entities import end_effectors, rank_entities
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, EpisodeError
from watchdog.io.atomic import atomic_write_bytes

#: How a failure episode counts (module docstring).
STATUSES = ("scored", "early", "missed", "no_affected")


@dataclasses.dataclass(frozen=True)
class EpisodeLocalisation:
    """The entity ranking of one scored episode at its first alarm.

    Attributes:
        episode_id: The episode's id.
        task: Its task (the confusion matrices are per task).
        failure: Its failure mode.
        affected: The entities the failure acts on.
        alarm_step: The first alarm step (at or after the onset).
        entities: The ranked entities in the episode's entity order (``exclude`` removed).
        ranking: Ranked entity names, best first (module docstring for ties).
        scores: Their attribution at ``alarm_step``, same order.
    """

    episode_id: str
    task: str
    failure: str
    affected: tuple[str, ...]
    alarm_step: int
    entities: tuple[str, ...]
    ranking: tuple[str, ...]
    scores: tuple[float, ...]

    @property
    def top(self) -> str:
        """The predicted entity: the first of the ranking."""
        return self.ranking[0]

    def hit(self, k: int) -> bool:
        """Top-``k`` hit: the first ``k`` ranked entities hold ``min(k, |A|)`` affected ones."""
        found = len(set(self.ranking[:k]) & set(self.affected))
        return found >= min(k, len(self.affected))

    @property
    def localised(self) -> bool:
        """The top-``|A|`` hit (top-1 for one affected entity, top-2 for two)."""
        return self.hit(len(self.affected))


def first_alarm(decisions: np.ndarray) -> int | None:
    """The first step of a (T,) boolean decision trace that alarms, or None."""
    d = np.asarray(decisions, dtype=bool)
    return int(np.argmax(d)) if d.any() else None


def status(episode: Episode, alarm: int | None) -> str | None:
    """How a failure episode counts (:data:`STATUSES`); None for an episode without failure."""
    onset = episode.onset_step
    if onset is None:
        return None
    if not episode.affected:
        return "no_affected"
    if alarm is None:
        return "missed"
    return "early" if alarm < onset else "scored"


def localise(
    episode: Episode,
    entity_scores: np.ndarray,
    alarm: int,
    *,
    exclude: Sequence[str] = (),
) -> EpisodeLocalisation:
    """The ranking of ``episode``'s entities at step ``alarm`` against its affected entities.

    Args:
        episode: A failure episode with affected entities.
        entity_scores: (T, C) attribution trace of ``episode``.
        alarm: The step to rank at (the first alarm).
        exclude: Entities never ranked.

    Raises:
        EpisodeError: the trace's shape, the step, or the affected entities do not fit the
            episode, or the trace is NaN at ``alarm``.
    """
    name = episode.episode_id or f"{episode.task}/seed={episode.seed}"
    s = np.asarray(entity_scores, dtype=np.float64)  # (T, C)
    if s.shape != (episode.T, episode.C):
        raise EpisodeError(
            f"episode {name!r}: entity scores have shape {s.shape}, expected "
            f"({episode.T}, {episode.C})"
        )
    if not 0 <= alarm < episode.T:
        raise EpisodeError(f"episode {name!r}: alarm step {alarm} is outside [0, {episode.T})")
    affected = episode.affected
    unknown = [n for n in affected if n not in episode.entity_names or n in exclude]
    if unknown or not affected:
        raise EpisodeError(
            f"episode {name!r}: affected entities {list(affected)} are not ranked entities of "
            f"{list(episode.entity_names)} (exclude {list(exclude)})"
        )
    try:
        ranked = rank_entities(s[alarm], episode.entity_names, tie_last=affected, exclude=exclude)
    except ConfigError as exc:
        raise EpisodeError(f"episode {name!r}: at alarm step {alarm}, {exc}") from None
    return EpisodeLocalisation(
        episode_id=episode.episode_id,
        task=episode.task,
        failure=episode.failure,
        affected=affected,
        alarm_step=int(alarm),
        entities=tuple(n for n in episode.entity_names if n not in exclude),
        ranking=tuple(n for n, _ in ranked),
        scores=tuple(v for _, v in ranked),
    )


def _rate(hits: Sequence[bool]) -> float:
    return float(np.mean(hits)) if len(hits) else float("nan")


def _block(results: Sequence[EpisodeLocalisation], counts: Mapping[str, int]) -> dict[str, Any]:
    sizes = sorted({len(r.affected) for r in results})
    return {
        "n": len(results),
        "top1": _rate([r.hit(1) for r in results]),
        "top2": _rate([r.hit(2) for r in results]),
        "localised": _rate([r.localised for r in results]),
        "k": sizes[0] if len(sizes) == 1 else None,
        "n_failure": sum(counts.values()),
        "n_early": counts.get("early", 0),
        "n_missed": counts.get("missed", 0),
        "n_no_affected": counts.get("no_affected", 0),
    }


def confusion(results: Sequence[EpisodeLocalisation]) -> dict[str, dict[str, Any]]:
    """Per-task confusion of predicted top entity against affected entity (module docstring).

    Returns:
        ``{task: {"entities": [names], "matrix": [[float]] (rows affected, columns
        predicted), "n": scored episodes}}``; entities in the order the episodes first name
        them (the episodes' entity order when they share it).
    """
    out: dict[str, dict[str, Any]] = {}
    for task in sorted({r.task for r in results}):
        rows = [r for r in results if r.task == task]
        names: list[str] = []
        for r in rows:
            for n in r.entities:
                if n not in names:
                    names.append(n)
        idx = {n: i for i, n in enumerate(names)}
        m = np.zeros((len(names), len(names)))  # (affected, predicted)
        for r in rows:
            if r.top in r.affected:
                m[idx[r.top], idx[r.top]] += 1.0
            else:
                for a in r.affected:
                    m[idx[a], idx[r.top]] += 1.0 / len(r.affected)
        out[task] = {"entities": names, "matrix": m.tolist(), "n": len(rows)}
    return out


def localisation_metrics(
    episodes: Sequence[Episode],
    entity_scores: Sequence[np.ndarray | None],
    first_alarms: Sequence[int | None],
    *,
    exclude: Sequence[str] = (),
) -> dict[str, Any]:
    """Top-1 / top-2 localisation accuracy, overall and per failure mode, and the confusion.

    Args:
        episodes: Test episodes; those without failure are ignored.
        entity_scores: (T_i, C) attribution trace per episode (None is allowed where the
            episode is not scored, e.g. for nominal episodes).
        first_alarms: First alarm step per episode (None: never alarms), from the calibrated
            decisions (:func:`first_alarm`).
        exclude: Entities never ranked (e.g. ``("gripper",)``).

    Returns:
        ``{"overall": block, "per_failure": {mode: block}, "confusion": {task: ...}}`` where a
        block is ``{"n" (scored), "top1", "top2", "localised", "k" (affected entities per
        episode, None when mixed), "n_failure", "n_early", "n_missed", "n_no_affected"}``;
        ready for ``evaluate --json`` under ``"localisation"``.

    Raises:
        ConfigError: the three sequences differ in length.
        EpisodeError: a scored episode's trace is missing or does not fit it.
    """
    if not len(episodes) == len(entity_scores) == len(first_alarms):
        raise ConfigError(
            f"localisation: {len(episodes)} episodes, {len(entity_scores)} entity-score traces "
            f"and {len(first_alarms)} first alarms; expected one of each per episode"
        )
    results: list[EpisodeLocalisation] = []
    counts: dict[str, dict[str, int]] = {}
    for ep, trace, alarm in zip(episodes, entity_scores, first_alarms, strict=True):
        st = status(ep, alarm)
        if st is None:
            continue
        per = counts.setdefault(ep.failure, {})
        per[st] = per.get(st, 0) + 1
        if st != "scored":
            continue
        if trace is None:
            raise EpisodeError(f"episode {ep.episode_id!r}: detected but has no entity scores")
        assert alarm is not None
        results.append(localise(ep, trace, alarm, exclude=exclude))
    total: dict[str, int] = {}
    for per in counts.values():
        for k, v in per.items():
            total[k] = total.get(k, 0) + v
    return {
        "overall": _block(results, total),
        "per_failure": {
            m: _block([r for r in results if r.failure == m], counts[m]) for m in sorted(counts)
        },
        "confusion": confusion(results),
    }


def plot_confusion(
    conf: Mapping[str, Mapping[str, Any]], path: str | Path, *, title: str = ""
) -> Path:
    """Save the per-task confusion matrices (:func:`confusion`) as one PNG, a panel per task.

    Cells are coloured by the share of their row (the affected entity's episodes) and
    annotated with the count. Written atomically; returns ``path``.

    Raises:
        ConfigError: ``conf`` holds no task.
    """
    if not conf:
        raise ConfigError(f"{path}: no scored episode, so no confusion matrix to plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(conf)
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 4.0), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        names = list(conf[task]["entities"])
        m = np.asarray(conf[task]["matrix"], dtype=np.float64).reshape(len(names), len(names))
        share = m / np.maximum(m.sum(axis=1, keepdims=True), 1e-12)
        ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
        for i, j in np.ndindex(m.shape):
            if m[i, j]:
                ax.text(j, i, f"{m[i, j]:g}", ha="center", va="center", fontsize=8,
                        color="white" if share[i, j] > 0.5 else "black")  # fmt: skip
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set(xlabel="predicted (top entity at the alarm)", ylabel="affected",
               title=f"{task} (n={conf[task].get('n', int(m.sum()))})")  # fmt: skip
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out = Path(path)
    atomic_write_bytes(out, buf.getvalue())
    return out


def evaluate_localisation(
    detector: Any,
    calibrator: Any,
    episodes: Sequence[Episode],
    scores: Sequence[np.ndarray],
) -> dict[str, Any] | None:
    """``evaluate``'s ``"localisation"`` block, or None when the detector does not attribute.

    The first alarms are the calibrator's (``calibrator.first_alarm(score, fps)``, the same
    decisions the online monitor makes); entity scores are computed only for the failure
    episodes that are detected, and the end effectors (:func:`end_effectors`) are excluded
    from the rankings.

    Args:
        detector: A fitted detector (``can_attribute``, ``entity_scores``).
        calibrator: Its fitted :class:`~watchdog.calibration.conformal.ConformalCalibrator`.
        episodes: The test episodes.
        scores: Their (T_i,) scores.

    Returns:
        :func:`localisation_metrics`' dict plus ``"exclude"`` (the unranked entities), or None.
    """
    can = getattr(detector, "can_attribute", None)
    if not callable(can) or not can():
        return None
    alarms = [
        calibrator.first_alarm(np.asarray(s), fps=ep.fps)
        for ep, s in zip(episodes, scores, strict=True)
    ]
    traces = [
        detector.entity_scores(ep) if status(ep, a) == "scored" else None
        for ep, a in zip(episodes, alarms, strict=True)
    ]
    names = sorted({n for ep in episodes for n in end_effectors(ep.entity_names)})
    out = localisation_metrics(episodes, traces, alarms, exclude=names)
    return {**out, "exclude": names}


def confusion_plots(out: str | Path, records: Sequence[Mapping[str, Any]]) -> list[Path]:
    """One confusion PNG per evaluate record with scored episodes: ``out/<detector>.png``.

    Records whose localisation is None (the detector does not attribute) or that scored no
    episode are skipped. Returns the written paths.
    """
    written = []
    for r in records:
        loc = r.get("localisation") or {}
        conf = loc.get("confusion") or {}
        if not conf:
            continue
        name = str(r["detector"])
        path = Path(out) / f"{name.replace(':', '-')}.png"
        n = (loc.get("overall") or {}).get("n")
        written.append(
            plot_confusion(conf, path, title=f"{name}: top entity at the first alarm (n={n})")
        )
    return written


def localisation_table(records: Sequence[Mapping[str, Any]]) -> str:
    """Markdown: per failure mode and detector (then pooled), the scored episodes, top-1,
    top-2 and localised accuracy (``–`` where nothing was scored or the detector does not
    attribute)."""

    def fmt(v: Any) -> str:
        return (
            "–"
            if v is None or (isinstance(v, float) and math.isnan(v))
            else (f"{v:.3f}" if isinstance(v, float) else str(v))
        )

    keys = ("n", "n_failure", "top1", "top2", "localised")
    lines = [
        "| mode / detector | affected | ranked | failures | top-1 | top-2 | localised |",
        "|---|---|---|---|---|---|---|",
    ]
    modes = sorted(
        {m for r in records for m in ((r.get("localisation") or {}).get("per_failure") or {})}
    )
    for m in [*modes, "all"]:
        for r in records:
            loc = r.get("localisation") or {}
            b = loc.get("overall") if m == "all" else (loc.get("per_failure") or {}).get(m)
            if loc and b is None:
                continue
            b = b or {}
            k = b.get("k")
            cells = [f"{m} / {r['detector']}", "–" if k is None else str(k)]
            cells += [fmt(b.get(key)) for key in keys]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
