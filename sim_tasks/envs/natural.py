"""Natural failures: label an episode from the simulator's privileged state (issue #19 item 5).

A learned policy fails by itself; nobody injected anything, so no nominal twin gives the onset.
These event rules label such an episode from what the simulator knows: the holding flag
(``proprio[:, 5]``: the grasp weld), the objects' world positions, the real grasp events
(``meta["events"]``, what the grasp rule did), the nominal plan's targets and order, and the
final task check. The onset is the recorded frame of the first violating event.

Rules, checked in this order for each release (holding 1 -> 0) of object ``o`` at frame ``r``:

``grasp_lost``
    ``o`` is let go in the air, away from its goal: table: more than 2 cm above its resting
    height and outside ``POS_TOL`` of its target; conveyor: outside every bin's opening.
``wrong_bin``
    (conveyor) ``o`` is let go above a bin that is not its own.
``misplaced``
    (table) ``o`` is set down (within 2 cm of its resting height) outside ``POS_TOL`` (xy) of
    its nominal target.

and over the episode:

``order_broken``
    (table) an object is grasped before one that precedes it in the nominal order; onset: that
    grasp's frame.
``not_picked``
    an object is never grasped; onset: conveyor: the first frame it has ridden past the end of
    the pick region (its deadline); table: the first grasp of an object after it in the order,
    else the last frame.
``timeout``
    the episode hit the time limit (``meta["truncated"]``, not a safe stop) with the task
    unfinished; onset: the last frame.
``unexplained``
    the task check failed and no rule fired (an object knocked over, pushed off its goal after
    release, ...); onset: the last frame.

``nominal``: the task check passed and no rule fired. The rules are checked against the
injected failure modes, whose kind each must recover (``tests/test_envs.py``): drop ->
grasp_lost; table misplacement and swap -> misplaced; conveyor misplacement -> grasp_lost (on
the conveyor a drop and a misplaced release are the same event: let go outside every bin);
order_violation -> order_broken; missed_object -> not_picked; wrong_bin and conveyor swap ->
wrong_bin. The natural onset is never before the injected one (the injection's onset is when
the behaviour departs; the event comes later), and equals it for a drop.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..conveyor_sorting import _BIN_INNER, _BIN_OF, _PICK_REGION, BINS
from ..table_setting import POS_TOL

NATURAL_MODES = (
    "grasp_lost",
    "wrong_bin",
    "misplaced",
    "order_broken",
    "not_picked",
    "timeout",
    "unexplained",
)
_IN_AIR = 0.02  # m above the resting height: let go in the air

__all__ = ["NATURAL_MODES", "natural_failure"]


def _bin_at(xy: np.ndarray) -> str | None:
    for name, (bx, by) in BINS.items():
        if abs(xy[0] - bx) < _BIN_INNER[0] and abs(xy[1] - by) < _BIN_INNER[1]:
            return name
    return None


def _release_rule(task: str, obj: str, pos: np.ndarray, target: Any, rest_z: float) -> str | None:
    if task == "conveyor_sorting":
        b = _bin_at(pos[:2])
        if b is None:
            return "grasp_lost"
        return None if b == _BIN_OF[obj] else "wrong_bin"
    far = float(np.hypot(pos[0] - target[0], pos[1] - target[1])) >= POS_TOL
    if not far:
        return None
    return "grasp_lost" if pos[2] - rest_z > _IN_AIR else "misplaced"


def natural_failure(episode: Any, nominal_plan: Any, outcome: Mapping[str, Any]) -> dict[str, Any]:
    """The natural failure mode and onset of a finished episode.

    Args:
        episode: The Episode (``proprio`` (T, 6), ``world_positions`` (T, C, 3), ``meta``).
        nominal_plan: The scene's nominal :class:`~sim_tasks.plan.Plan` (targets and order).
        outcome: The task check (:func:`sim_tasks.outcome.outcome`).

    Returns:
        ``{"mode", "onset_step", "events": [{"rule", "obj", "frame"}, ...]}``; ``mode`` is
        ``"nominal"`` and ``onset_step`` None when nothing fired and the task succeeded.
    """
    task = episode.task
    names = list(episode.entity_names)
    world = np.asarray(episode.world_positions)  # (T, C, 3)
    held = np.asarray(episode.proprio)[:, 5] > 0.5  # (T,)
    T = episode.T
    targets = {t.obj: t.target for t in nominal_plan.tasks}
    order = [t.obj for t in nominal_plan.tasks]
    rest = {o: float(world[0, names.index(o), 2]) for o in order}
    grasps = [(e["obj"], int(e["frame"])) for e in episode.meta["events"] if e["event"] == "grasp"]
    fired: list[dict[str, Any]] = []

    # releases: holding 1 -> 0 at frame r; the object is the one last grasped
    g = 0
    holding: str | None = None
    for r in range(1, T):
        while g < len(grasps) and grasps[g][1] <= r:
            holding = grasps[g][0]
            g += 1
        if held[r - 1] and not held[r] and holding is not None:
            pos = world[r, names.index(holding)]
            rule = _release_rule(task, holding, pos, targets[holding], rest[holding])
            if rule is not None:
                fired.append({"rule": rule, "obj": holding, "frame": r})
            holding = None

    picked = list(dict.fromkeys(o for o, _ in grasps))
    if task == "table_setting":
        rank = {o: i for i, o in enumerate(order)}
        best = -1
        for o, f in grasps:
            if rank[o] < best:
                fired.append({"rule": "order_broken", "obj": o, "frame": f})
                break
            best = max(best, rank[o])
    for o in order:
        if o in picked:
            continue
        if task == "conveyor_sorting":
            past = np.nonzero(world[:, names.index(o), 0] > _PICK_REGION[1])[0]
            f = int(past[0]) if len(past) else T - 1
        else:
            later = [fr for ob, fr in grasps if order.index(ob) > order.index(o)]
            f = min(later) if later else T - 1
        fired.append({"rule": "not_picked", "obj": o, "frame": f})

    ok = bool(outcome["task_success"])
    if not ok and not fired:
        stopped = episode.meta.get("stopped_at_frame") is not None
        rule = "timeout" if episode.meta.get("truncated") and not stopped else "unexplained"
        fired.append({"rule": rule, "obj": None, "frame": T - 1})
    if not fired:
        return {"mode": "nominal", "onset_step": None, "events": []}
    first = min(fired, key=lambda e: e["frame"])
    return {"mode": first["rule"], "onset_step": first["frame"], "events": fired}
