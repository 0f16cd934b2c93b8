"""``watchdog policy train|eval``: behaviour-cloning policies in the simulated loop (issue #19).

::

    watchdog policy train --task table_setting --data DIR --out P [--kind mlp|flow] [--steps N]
                          [--features full|objects|state|task] [--dagger N [--dagger-rollouts 20]]
    watchdog policy eval --policy P [--episodes 20] [--seed 100000] [--json OUT] [--expert]
                         [--feedback-expert] [--stress] [--ensemble M] [--replan K]
    watchdog policy generate --policy P --out DIR [--episodes 20] [--seed 200000] [--stress]

``train`` fits on ``DIR``'s train split (nominal demonstrations, e.g. ``watchdog generate``) and
writes ``P/policy.json`` + ``P/weights.safetensors`` (with ``--dagger N``: N rounds of DAgger
from the scripted expert after the behaviour cloning, :mod:`sim_tasks.policies.dagger`);
With ``--features task`` the policy observes the simulator's task state and acts at the control
rate; the state-feedback expert re-runs the train split's scenes for the demonstrations and labels
the DAgger rollouts (:mod:`sim_tasks.policies.task`). ``eval`` rolls the policy out in the
task's Gymnasium environment on scene seeds ``seed .. seed + episodes - 1`` and prints the
success rate (the generator's task check), with ``--expert`` the scripted expert's on the same
seeds next to it. ``generate`` writes a natural-failure dataset: the rollouts in
``DIR/test.h5``, each labelled by :func:`sim_tasks.envs.natural_failure`, and
``DIR/manifest.json`` with the per-mode counts, onsets and digests. ``--stress`` runs every
episode under the stress distribution (benign variations, object mass and friction:
:mod:`failure_injectors.stress`); ``--ensemble M`` turns on temporal ensembling of the
overlapping chunks (weight ``exp(-M j)`` for the chunk predicted ``j`` frames ago), ``--replan
K`` executes K frames of each predicted chunk before predicting the next.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, overload

from watchdog.cli._args import Subparsers
from watchdog.core.errors import UnknownNameError
from watchdog.core.params import count, positive_int

_FEATURES = ("full", "objects", "state", "task")  # sim_tasks.policies.FEATURES (MuJoCo)


class _Kinds(Sequence[str]):
    """``sim_tasks.policies.KINDS`` as ``--kind``'s choices, read when argparse first uses them.

    Importing :mod:`sim_tasks` loads MuJoCo; the tree of every verb is built on each call of
    ``watchdog``, and only ``watchdog policy`` should pay for it.
    """

    @staticmethod
    def _kinds() -> tuple[str, ...]:
        from sim_tasks.policies import KINDS

        return tuple(KINDS)

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[str]: ...
    def __getitem__(self, i: int | slice) -> str | Sequence[str]:
        return self._kinds()[i]

    def __len__(self) -> int:
        return len(self._kinds())

    def __iter__(self) -> Iterator[str]:
        return iter(self._kinds())


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "policy",
        help="train / evaluate a behaviour-cloning policy (sim loop)",
        description=__doc__.split("\n\n")[0],
    )
    verbs = p.add_subparsers(dest="verb", required=True)
    t = verbs.add_parser("train", help="behaviour cloning on nominal demonstrations")
    t.add_argument("--task", required=True)
    t.add_argument("--data", required=True, type=Path, help="dataset directory (train split)")
    t.add_argument("--out", required=True, type=Path, help="policy directory to write")
    # choices set on the action, not passed: add_argument would format them (import) at once
    t.add_argument("--kind", default="mlp").choices = _Kinds()
    t.add_argument("--chunk", type=positive_int, default=4, help="actions per predicted chunk")
    t.add_argument("--hidden", type=positive_int, default=256)
    t.add_argument("--layers", type=positive_int, default=3)
    t.add_argument("--steps", type=positive_int, default=3000, help="optimiser steps")
    t.add_argument("--batch", type=positive_int, default=256)
    t.add_argument("--seed", type=count, default=0)
    t.add_argument("--features", choices=_FEATURES, default="full", help="policy inputs")
    t.add_argument("--ensemble", type=_ensemble, default=None, help="temporal ensembling m")
    t.add_argument("--replan", type=positive_int, default=1, help="frames per predicted chunk")
    t.add_argument("--dagger", type=count, default=0, help="DAgger iterations after BC")
    t.add_argument("--dagger-rollouts", type=positive_int, default=20, help="per iteration")
    t.add_argument(
        "--dagger-beta", type=_unit, default=0.5, help="expert share, iteration i: beta**i"
    )
    t.add_argument(
        "--dagger-noise", type=_ensemble, default=0.0, help="expert disturbance std, metres"
    )
    t.add_argument(
        "--workers", type=positive_int, default=1,
        help="--features task: processes for the expert's rollouts (same result for any number)",
    )  # fmt: skip
    t.set_defaults(func=run, step=_train)
    e = verbs.add_parser("eval", help="success rate of a policy over scene seeds")
    e.add_argument("--policy", required=True, type=Path)
    e.add_argument("--episodes", type=positive_int, default=20)
    e.add_argument("--seed", type=count, default=100000, help="first scene seed")
    e.add_argument("--expert", action="store_true", help="also roll out the scripted expert")
    e.add_argument(
        "--feedback-expert", action="store_true", help="also roll out the state-feedback expert"
    )
    e.add_argument("--json", type=Path, default=None, help="write the full result here")
    _rollout_options(e)
    e.set_defaults(func=run, step=_eval)
    g = verbs.add_parser("generate", help="natural-failure dataset of the policy's rollouts")
    g.add_argument("--policy", required=True, type=Path)
    g.add_argument("--out", required=True, type=Path)
    g.add_argument("--episodes", type=positive_int, default=20)
    g.add_argument("--seed", type=count, default=200000, help="first scene seed")
    g.add_argument("--overwrite", action="store_true")
    _rollout_options(g)
    g.set_defaults(func=run, step=_generate)


def _rollout_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stress", action="store_true", help="the stress distribution")
    p.add_argument(
        "--ensemble", type=_ensemble, default=None, help="temporal ensembling m (override)"
    )
    p.add_argument("--replan", type=positive_int, default=None, help="frames per chunk (override)")


def _unit(v: str) -> float:
    b = float(v)
    if not (0.0 <= b <= 1.0):
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {v!r}")
    return b


def _ensemble(v: str) -> float:
    m = float(v)
    if not (m >= 0 and m < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {v!r}")
    return m


def _load(ns: argparse.Namespace) -> Any:
    from sim_tasks.policies import BCPolicy

    policy = BCPolicy.load(ns.policy)
    if ns.ensemble is not None:
        policy.config.ensemble = ns.ensemble
    if ns.replan is not None:
        policy.config.replan = ns.replan
    policy.config.check()  # one line for a bad combination (replan > chunk, ensemble + replan)
    return policy


def _env(ns: argparse.Namespace, cfg: Any) -> Any:
    """The rollout env: the task's plain one, or under the stress distribution."""
    import sim_tasks.envs as envs

    env = envs.WatchdogEnv(cfg.task, image_size=cfg.image_size, fps=cfg.fps)
    if not ns.stress:
        return env
    from failure_injectors.stress import Stress

    return Stress(env)


def _train(ns: argparse.Namespace) -> dict[str, Any]:
    from sim_tasks import SCENES
    from sim_tasks.policies import PolicyConfig, train_policy
    from sim_tasks.policies.dagger import train_dagger
    from watchdog.formats import load_episodes

    if ns.task not in SCENES:
        raise UnknownNameError(f"unknown task {ns.task!r}; known tasks: {', '.join(SCENES)}")
    eps = load_episodes(ns.data, "train")
    cfg = PolicyConfig(
        ns.task, kind=ns.kind, chunk=ns.chunk, hidden=ns.hidden, layers=ns.layers,
        steps=ns.steps, batch=ns.batch, seed=ns.seed, features=ns.features, ensemble=ns.ensemble,
        replan=ns.replan,
    )  # fmt: skip
    if ns.features == "task":  # the state-feedback expert re-runs the scenes, labels DAgger
        from sim_tasks.policies.task import train_task_policy

        policy = train_task_policy(
            eps, cfg, iterations=ns.dagger, rollouts=ns.dagger_rollouts, beta=ns.dagger_beta,
            noise=ns.dagger_noise, data=str(ns.data), workers=ns.workers,
        )  # fmt: skip
    elif ns.dagger:
        policy = train_dagger(
            eps, cfg, iterations=ns.dagger, rollouts=ns.dagger_rollouts, beta=ns.dagger_beta,
            noise=ns.dagger_noise, data=str(ns.data),
        )  # fmt: skip
    else:
        policy = train_policy(eps, cfg, data=str(ns.data))
    policy.save(ns.out)
    return {"policy": str(ns.out), "kind": ns.kind, **policy.record}


def _eval(ns: argparse.Namespace) -> dict[str, Any]:
    import sim_tasks.envs as envs
    from sim_tasks.policies import evaluate_policy

    policy = _load(ns)
    cfg = policy.config
    seeds = range(ns.seed, ns.seed + ns.episodes)
    kw = {"image_size": cfg.image_size, "fps": cfg.fps}
    res = evaluate_policy(policy, cfg.task, seeds, env=_env(ns, cfg), **kw)
    res["policy"] = str(ns.policy)
    res["kind"] = cfg.kind
    res["distribution"] = "stress" if ns.stress else "nominal"
    if ns.expert:
        ex = evaluate_policy(envs.ExpertPolicy(), cfg.task, seeds, env=_env(ns, cfg), **kw)
        res["expert_success_rate"] = ex["success_rate"]
    if ns.feedback_expert:
        from sim_tasks.policies.feedback import FeedbackExpert

        env = _env(ns, cfg)
        fb = evaluate_policy(FeedbackExpert(env), cfg.task, seeds, env=env, **kw)
        res["feedback_expert_success_rate"] = fb["success_rate"]
        res["feedback_expert_grasps_per_episode"] = fb["grasps_per_episode"]
    return res


def _generate(ns: argparse.Namespace) -> dict[str, Any]:
    from sim_tasks.policies import generate_natural

    policy = _load(ns)
    seeds = range(ns.seed, ns.seed + ns.episodes)
    dist = "stress" if ns.stress else "nominal"
    env = _env(ns, policy.config)
    return generate_natural(
        policy, ns.out, seeds, overwrite=ns.overwrite, env=env, distribution=dist
    )


def run(ns: argparse.Namespace) -> int:
    """Run the verb's step (train, eval, generate); print its record, the rollouts left out."""
    from watchdog.io.atomic import atomic_write_json

    out = ns.step(ns)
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
