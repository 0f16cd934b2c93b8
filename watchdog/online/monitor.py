"""The online monitor: a detector's stream plus the conformal threshold, one step at a time.

On the same steps, ``OnlineMonitor.update`` returns exactly the batch ``detector.score`` values
(tests check this for every detector, on episodes with leading, interior and total gaps), and
its alarm is the calibrator's causal stream (``ConformalCalibrator.stream``): the sequential
rule 1(S_t > η) of B.4.3 for ``band="max"``, or a band / persistence statistic W_t > η, equal
to ``calibrator.decide`` on the batch scores. Observations are filled with the same
causal rule as every offline loader (:func:`~watchdog.core.episode.forward_fill`).

Where the detector attributes (``detector.can_attribute()``, issue #22), each step also records
the stream's (C,) entity scores (equal to ``detector.entity_scores`` on the batch), and
:meth:`OnlineMonitor.entity_ranking` ranks the entities at any step; the ranking at the first
alarm is kept as ``log.alarm_entities``. End effectors (names containing ``"gripper"``) are
left out of the rankings, as in the localisation metric (:mod:`watchdog.evaluation.localisation`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from watchdog.calibration.conformal import ConformalCalibrator
from watchdog.core.entities import end_effectors, rank_entities
from watchdog.core.episode import CausalFill, Episode
from watchdog.core.errors import EpisodeError, NotFittedError
from watchdog.detectors.base import Detector, StreamScorer, stream_entity_scores


@dataclass
class Observation:
    """One step of tracks: positions (C, 2) pixels and validity (C,)."""

    positions: np.ndarray
    valid: np.ndarray


@dataclass
class MonitorLog:
    scores: list[float] = field(default_factory=list)
    alarms: list[bool] = field(default_factory=list)
    statistics: list[float] = field(default_factory=list)  # the calibrator's W_t (band, persist)
    latency_ms: list[float] = field(default_factory=list)
    first_alarm: int | None = None
    #: (C,) entity scores per step (detectors that attribute only; empty otherwise).
    entity_scores: list[np.ndarray] = field(default_factory=list)
    #: The entity ranking at the first alarm: [{"entity", "score"}, ...], best first.
    alarm_entities: list[dict[str, Any]] | None = None


class OnlineMonitor:
    """Online failure monitor.

    Args:
        detector: A fitted detector.
        calibrator: A fitted :class:`ConformalCalibrator`.

    Example::

        mon = OnlineMonitor(det, cal)
        mon.reset(template_episode)
        for t in range(T):
            score, alarm = mon.update(Observation(pos[t], valid[t]))
            if alarm: break  # the paper's safe-stop
    """

    def __init__(self, detector: Detector, calibrator: ConformalCalibrator) -> None:
        self.detector = detector
        self.calibrator = calibrator
        self._stream: StreamScorer | None = None
        self._C = 0
        self.log = MonitorLog()

    def reset(self, template: Episode) -> None:
        """Start a new episode; ``template`` gives the task, entities, image size and fps."""
        if not hasattr(self.calibrator, "threshold_"):
            raise NotFittedError("OnlineMonitor: the calibrator is not fitted")
        self._stream = self.detector.stream(template)
        self._C = template.C
        self._names = template.entity_names
        self._fill = CausalFill(self._C)
        self._decide = self.calibrator.stream(fps=template.fps)  # band + persistence, causal
        can = getattr(self.detector, "can_attribute", None)  # duck-typed detectors too
        self._attributes = bool(can()) if callable(can) else False
        self._exclude = end_effectors(self._names)
        self.log = MonitorLog()

    def update(
        self, observation: Observation | tuple[np.ndarray, np.ndarray] | dict[str, Any]
    ) -> tuple[float, bool]:
        """Consume one step; return (score, alarm)."""
        if self._stream is None:
            raise NotFittedError("OnlineMonitor: call reset(template) before update()")
        if isinstance(observation, dict):
            pos, valid = observation["positions"], observation["valid"]
        elif isinstance(observation, Observation):
            pos, valid = observation.positions, observation.valid
        else:
            pos, valid = observation
        pos = np.asarray(pos, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool)
        t = len(self.log.scores)
        if pos.shape != (self._C, 2) or valid.shape != (self._C,):
            raise EpisodeError(
                f"observation at step {t}: positions must be ({self._C}, 2) and valid ({self._C},), "
                f"got {pos.shape} and {valid.shape}"
            )
        bad = valid & ~np.isfinite(pos).all(-1)
        if bad.any():
            raise EpisodeError(
                f"observation at step {t}: non-finite coordinate for entity {self._names[int(np.argmax(bad))]!r}"
            )
        # The one causal fill rule (episode.forward_fill, B.1 without its look-ahead): an invalid
        # entity holds its last valid centroid, zeros before its first; whatever the caller put
        # at an invalid entry is ignored, as the offline episode's loaders ignore it.
        pos = self._fill.update(pos, valid)
        t0 = time.perf_counter()
        score = float(self._stream.update(pos, valid))
        self.log.latency_ms.append(1e3 * (time.perf_counter() - t0))
        statistic, alarm = self._decide.update(score)  # 1(W_t > η); W = S for band="max", k=1
        self.log.statistics.append(statistic)
        self.log.scores.append(score)
        self.log.alarms.append(alarm)
        if self._attributes:
            row = stream_entity_scores(self._stream)
            if row is not None:
                self.log.entity_scores.append(row)
        if alarm and self.log.first_alarm is None:
            self.log.first_alarm = t
            ranking = self.entity_ranking(t)
            if ranking is not None:
                self.log.alarm_entities = [{"entity": n, "score": v} for n, v in ranking]
        return score, alarm

    def entity_ranking(self, step: int | None = None) -> list[tuple[str, float]] | None:
        """Entities by attribution at ``step`` (default: the last), best first, end effectors
        left out; None where the detector does not attribute or nothing was scored yet."""
        if not self.log.entity_scores:
            return None
        row = self.log.entity_scores[-1 if step is None else step]
        return rank_entities(row, self._names, exclude=self._exclude)

    def run(self, episode: Episode, stop_at_alarm: bool = False) -> MonitorLog:
        """Feed a recorded episode step by step."""
        self.reset(episode)
        for t in range(episode.T):
            _, alarm = self.update((episode.positions[t], episode.valid[t]))
            if alarm and stop_at_alarm:
                break
        return self.log
