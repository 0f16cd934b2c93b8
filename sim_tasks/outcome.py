"""The task check of a finished episode: did the scene end in its goal state, in the right order?

Used by the generator (the failure label of an injected episode is checked against it), the gym
environments and the learned policies' evaluation.
"""

from __future__ import annotations

from typing import Any

from watchdog.core.episode import Episode

from .scene import Scene

# Tasks whose objects must be picked in the nominal plan's order (paper C.1).
ORDERED_TASKS = frozenset({"table_setting"})


def outcome(scene: Scene, episode: Episode, nominal_plan: Any) -> dict[str, Any]:
    """The task check of a finished episode (call right after its rollout, scene in final state).

    Returns a JSON dict: ``breakdown`` (per-object final-state success, as ``scene.success()``
    judges it), ``final_state_ok``, ``picked`` (objects in the order they were grasped),
    ``order_ok`` (ordered tasks: the grasps follow the nominal order; None elsewhere), for
    scenes with bins ``bins`` (where each object ended) and ``goal_bins``, and ``task_success``:
    final state ok and order ok.
    """
    bd = {k: bool(v) for k, v in episode.meta["success_breakdown"].items()}
    picked: list[str] = []
    for e in episode.meta["events"]:
        if e["event"] == "grasp" and e["obj"] not in picked:
            picked.append(e["obj"])
    order_ok: bool | None = None
    if scene.name in ORDERED_TASKS:
        rank = {o: i for i, o in enumerate(nominal_plan.objects)}
        ranks = [rank[o] for o in picked]
        order_ok = ranks == sorted(ranks)
    out: dict[str, Any] = {
        "breakdown": bd,
        "final_state_ok": all(bd.values()),
        "picked": picked,
        "order_ok": order_ok,
    }
    in_bin = getattr(scene, "in_bin", None)
    if in_bin is not None:
        out["bins"] = {o: in_bin(o) for o in scene.objects}
        out["goal_bins"] = {t.obj: t.label.split(":", 1)[1] for t in nominal_plan.tasks}
    out["task_success"] = bool(out["final_state_ok"] and order_ok is not False)
    return out
