"""``watchdog policy train|eval``: behaviour-cloning policies in the simulated loop (issue #19).

::

    watchdog policy train --task table_setting --data DIR --out P [--kind mlp|flow] [--steps N]
    watchdog policy eval --policy P [--episodes 20] [--seed 100000] [--json OUT] [--expert]
    watchdog policy generate --policy P --out DIR [--episodes 20] [--seed 200000]

``train`` fits on ``DIR``'s train split (nominal demonstrations, e.g. ``watchdog generate``) and
writes ``P/policy.json`` + ``P/weights.safetensors``; ``eval`` rolls the policy out in the
task's Gymnasium environment on scene seeds ``seed .. seed + episodes - 1`` and prints the
success rate (the generator's task check), with ``--expert`` the scripted expert's on the same
seeds next to it. ``generate`` writes a natural-failure dataset: the rollouts in
``DIR/test.h5``, each labelled by :func:`sim_tasks.envs.natural_failure`, and
``DIR/manifest.json`` with the per-mode counts, onsets and digests.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from watchdog.core.errors import UnknownNameError
from watchdog.core.params import ArgumentParser, count, positive_int
from watchdog.formats import load_episodes
from watchdog.io.atomic import atomic_write_json


def build_parser() -> argparse.ArgumentParser:
    from sim_tasks.policies import KINDS

    p = ArgumentParser(prog="watchdog policy", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="verb", required=True)
    t = sub.add_parser("train", help="behaviour cloning on nominal demonstrations")
    t.add_argument("--task", required=True)
    t.add_argument("--data", required=True, type=Path, help="dataset directory (train split)")
    t.add_argument("--out", required=True, type=Path, help="policy directory to write")
    t.add_argument("--kind", choices=KINDS, default="mlp")
    t.add_argument("--chunk", type=positive_int, default=4, help="actions per predicted chunk")
    t.add_argument("--hidden", type=positive_int, default=256)
    t.add_argument("--layers", type=positive_int, default=3)
    t.add_argument("--steps", type=positive_int, default=3000, help="optimiser steps")
    t.add_argument("--batch", type=positive_int, default=256)
    t.add_argument("--seed", type=count, default=0)
    e = sub.add_parser("eval", help="success rate of a policy over scene seeds")
    e.add_argument("--policy", required=True, type=Path)
    e.add_argument("--episodes", type=positive_int, default=20)
    e.add_argument("--seed", type=count, default=100000, help="first scene seed")
    e.add_argument("--expert", action="store_true", help="also roll out the scripted expert")
    e.add_argument("--json", type=Path, default=None, help="write the full result here")
    g = sub.add_parser("generate", help="natural-failure dataset of the policy's rollouts")
    g.add_argument("--policy", required=True, type=Path)
    g.add_argument("--out", required=True, type=Path)
    g.add_argument("--episodes", type=positive_int, default=20)
    g.add_argument("--seed", type=count, default=200000, help="first scene seed")
    g.add_argument("--overwrite", action="store_true")
    return p


def _train(ns: argparse.Namespace) -> dict[str, Any]:
    from sim_tasks import SCENES
    from sim_tasks.policies import PolicyConfig, train_policy

    if ns.task not in SCENES:
        raise UnknownNameError(f"unknown task {ns.task!r}; known tasks: {', '.join(SCENES)}")
    eps = load_episodes(ns.data, "train")
    cfg = PolicyConfig(
        ns.task, kind=ns.kind, chunk=ns.chunk, hidden=ns.hidden, layers=ns.layers,
        steps=ns.steps, batch=ns.batch, seed=ns.seed,
    )  # fmt: skip
    policy = train_policy(eps, cfg, data=str(ns.data))
    policy.save(ns.out)
    return {"policy": str(ns.out), "kind": ns.kind, **policy.record}


def _eval(ns: argparse.Namespace) -> dict[str, Any]:
    import sim_tasks.envs as envs
    from sim_tasks.policies import BCPolicy, evaluate_policy

    policy = BCPolicy.load(ns.policy)
    cfg = policy.config
    seeds = range(ns.seed, ns.seed + ns.episodes)
    res = evaluate_policy(policy, cfg.task, seeds, image_size=cfg.image_size, fps=cfg.fps)
    res["policy"] = str(ns.policy)
    res["kind"] = cfg.kind
    if ns.expert:
        ex = evaluate_policy(
            envs.ExpertPolicy(), cfg.task, seeds, image_size=cfg.image_size, fps=cfg.fps
        )
        res["expert_success_rate"] = ex["success_rate"]
    return res


def main(a: argparse.Namespace | Sequence[str]) -> int:
    """Entry point of ``watchdog policy`` (``a.args``: the remaining argv strings)."""
    argv = list(a.args) if isinstance(a, argparse.Namespace) else list(a)
    ns = build_parser().parse_args(argv)
    if ns.verb == "generate":
        from sim_tasks.policies import BCPolicy, generate_natural

        policy = BCPolicy.load(ns.policy)
        seeds = range(ns.seed, ns.seed + ns.episodes)
        out = generate_natural(policy, ns.out, seeds, overwrite=ns.overwrite)
    else:
        out = _train(ns) if ns.verb == "train" else _eval(ns)
    if getattr(ns, "json", None) is not None:
        atomic_write_json(ns.json, out)
    brief = {k: v for k, v in out.items() if k != "results"}
    print(json.dumps(brief, indent=2))
    if ns.verb == "eval":
        print(
            f"success rate {out['success_rate']:.3f} over {out['episodes']} episodes",
            file=sys.stderr,
        )
    return 0
