"""Exact onsets: the first recorded frame at which an episode departs from its nominal twin.

Definition (used for every failure label): the *nominal twin* of an injected episode is the
rollout of the same scene, seed and benign variation without the failure injector. The onset is
the first frame ``t`` at which *any* recorded array differs (exact float equality) between the
two: ``positions``, ``valid``, ``world_positions``, ``actions`` or ``proprio``. If the common
prefix is identical and one episode is longer, the onset is the shorter length.

Using every array (not only entity positions) matters: a plan edit changes the controller's
command (``actions``) one or more frames before any object visibly moves, and a drop clears the
``holding`` flag (``proprio``) before the object has fallen a pixel. The onset is therefore the
first moment the *robot's behaviour* departs, which is when a causal monitor could first know.

With mask perception the twin is still simulated without rendering: ``positions`` / ``valid``
are then compared only through the physical arrays (``world_positions``, ``actions``,
``proprio``), which fully determine the rendered masks (same model, same state, deterministic
renderer). ``tests/test_injectors_onset.py`` checks this on a rendered case.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from watchdog.core.episode import Episode

ALL_FIELDS = ("positions", "valid", "world_positions", "actions", "proprio")
PHYSICAL_FIELDS = ("world_positions", "actions", "proprio")


def first_difference(a: Episode, b: Episode, fields: Sequence[str] = ALL_FIELDS) -> int | None:
    """First frame where any of ``fields`` differs between ``a`` and ``b``; None if identical.

    Args:
        a, b: Episodes of the same task (arrays (T_a, ...) and (T_b, ...)).
        fields: Array fields to compare; a field that is None in both is skipped.

    Returns:
        The onset frame in ``[0, min(T_a, T_b)]``, or None when every field is equal over the
        full (equal) length.
    """
    n = min(a.T, b.T)
    onset: int | None = None
    for f in fields:
        x, y = getattr(a, f), getattr(b, f)
        if x is None and y is None:
            continue
        if x is None or y is None or x.shape[1:] != y.shape[1:]:
            return 0
        diff = (x[:n] != y[:n]).reshape(n, -1).any(axis=1)  # (n,)
        if diff.any():
            t = int(np.argmax(diff))
            onset = t if onset is None else min(onset, t)
    if onset is None and a.T != b.T:
        onset = n
    return onset
