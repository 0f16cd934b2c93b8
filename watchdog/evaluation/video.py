"""Annotated alarm videos: tracks, per-entity anomaly colours, a score bar and the alarm.

What the benchmark's ``videos/`` show (an evaluation output, drawn with OpenCV); reading and
writing the frames is :mod:`watchdog.io.video`'s.
"""

from __future__ import annotations

import numpy as np

from watchdog.core.entities import end_effectors, rank_entities
from watchdog.core.episode import Episode

_PALETTE = np.array(
    [(60, 180, 75), (230, 25, 75)], dtype=np.float64
)  # nominal green -> anomalous red (RGB)


def annotate(
    frames: np.ndarray,
    episode: Episode,
    score: np.ndarray,
    threshold: float,
    entity_scores: np.ndarray | None = None,
) -> np.ndarray:
    """Overlay tracks, per-entity anomaly colours, a score bar, the threshold and the alarm.

    Args:
        frames: (T, H, W, 3) uint8 RGB, at the episode's image size.
        episode: The scored episode (positions in the frames' pixels).
        score: (T,) failure score.
        threshold: Conformal threshold η (inf: never alarms).
        entity_scores: Optional (T, C) per-entity anomaly in units of η (1 = at threshold); when
            absent every entity takes the global score's colour. With them, the entity that
            ranks first at the alarm step (end effectors left out, as in
            :mod:`watchdog.evaluation.localisation`) is ringed and named from the alarm on.

    Returns:
        (T, H + 18, W, 3) uint8 frames with a score bar strip under each image.
    """
    import cv2

    T, H, W, _ = frames.shape
    n = min(T, episode.T)
    finite = np.isfinite(threshold) and threshold > 0
    top = max(float(np.max(score[:n])), threshold if finite else 0.0, 1e-12)
    rel = score / threshold if finite else score / top
    ent = entity_scores if entity_scores is not None else np.repeat(rel[:, None], episode.C, 1)
    out = np.zeros((n, H + 18, W, 3), np.uint8)
    alarm_at = (
        int(np.argmax(score > threshold)) if finite and (score[:n] > threshold).any() else None
    )
    blamed = _alarm_entity(episode, entity_scores, alarm_at)
    for t in range(n):
        img = np.array(frames[t], copy=True)  # a copy: never draw on the caller's frames
        for c in range(episode.C):
            a = float(np.clip(ent[t, c], 0.0, 1.0))
            col = tuple(int(v) for v in (1 - a) * _PALETTE[0] + a * _PALETTE[1])
            pts = episode.positions[: t + 1, c].round().astype(np.int32)
            if len(pts) > 1:
                cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, col, 1, cv2.LINE_AA)
            x, y = pts[-1]
            cv2.circle(
                img,
                (int(x), int(y)),
                4 if episode.valid[t, c] else 2,
                col,
                -1 if episode.valid[t, c] else 1,
            )
        bar = np.full((18, W, 3), 32, np.uint8)
        fill = int(np.clip(score[t] / top, 0, 1) * (W - 1))
        alarm = alarm_at is not None and t >= alarm_at
        bar[3:15, :fill] = (230, 25, 75) if alarm else (60, 140, 220)
        if finite:
            x = int(np.clip(threshold / top, 0, 1) * (W - 1))
            bar[:, max(0, x - 1) : x + 1] = 255
        if alarm:
            cv2.putText(
                img, "ALARM", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 40, 40), 1, cv2.LINE_AA
            )
            if blamed is not None:  # the top entity at the alarm: a white ring and its name
                x, y = (int(v) for v in episode.positions[t, blamed].round())
                cv2.circle(img, (x, y), 8, (255, 255, 255), 1, cv2.LINE_AA)
                cv2.putText(
                    img,
                    episode.entity_names[blamed],
                    (min(max(0, x + 9), W - 8), max(10, y - 6)),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.35,
                    (255, 255, 255),
                    1,
                    cv2.LINE_AA,
                )
        out[t, :H] = img
        out[t, H:] = bar
    return out


def _alarm_entity(
    episode: Episode, entity_scores: np.ndarray | None, alarm_at: int | None
) -> int | None:
    """Index of the entity ranked first at the alarm step (end effectors unranked), or None."""
    if entity_scores is None or alarm_at is None:
        return None
    names = episode.entity_names
    ranked = rank_entities(entity_scores[alarm_at], names, exclude=end_effectors(names))
    return names.index(ranked[0][0]) if ranked else None
