"""Entity roles and rankings, shared by the localisation metric, the online monitor and the
annotated videos: which entities are end effectors, and the entities ranked by attribution."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from watchdog.core.errors import ConfigError

#: Entities whose name contains this are the robot's end effector: never ranked by
#: :func:`watchdog.evaluation.localisation.evaluate_localisation` (the gripper moves in every episode and touches every object,
#: so naming it localises nothing; no injection names it as affected).
END_EFFECTOR = "gripper"


def end_effectors(names: Sequence[str]) -> tuple[str, ...]:
    """The entity names that are end effectors (contain :data:`END_EFFECTOR`)."""
    return tuple(n for n in names if END_EFFECTOR in n)


def rank_entities(
    row: np.ndarray,
    names: Sequence[str],
    *,
    tie_last: Sequence[str] = (),
    exclude: Sequence[str] = (),
) -> list[tuple[str, float]]:
    """Entities ordered by attribution, highest first.

    Args:
        row: (C,) attribution at one step (``entity_scores[t]``); +-inf allowed.
        names: The C entity names.
        tie_last: Among equal scores, these come after the others (the metric passes the
            affected entities here); then the entity order decides.
        exclude: Entities left out of the ranking.

    Returns:
        ``[(name, score), ...]`` best first.

    Raises:
        ConfigError: ``row`` does not have one value per entity, or holds NaN.
    """
    r = np.asarray(row, dtype=np.float64)
    if r.shape != (len(names),):
        raise ConfigError(f"entity scores: expected {len(names)} values, got shape {r.shape}")
    if np.isnan(r).any():
        bad = [n for n, v in zip(names, r, strict=True) if math.isnan(v)]
        raise ConfigError(f"entity scores: NaN for {bad}")
    last = set(tie_last)
    order = sorted(
        (i for i, n in enumerate(names) if n not in exclude),
        key=lambda i: (-r[i], names[i] in last, i),
    )
    return [(names[i], float(r[i])) for i in order]
