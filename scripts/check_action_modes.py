"""Env + scripted expert in each action mode against the "ee" mode (issue #19, docs/gym.md).

For each ``task:embodiment:mode`` it rolls the expert out in the default ``"ee"`` mode and in
``mode`` from the same seed and prints the frame counts, whether the Episodes are identical
(``Episode.digest()``), the task check, and for ``"joint"`` whether every recorded joint target
lies in the action box. Example::

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python scripts/check_action_modes.py \\
        table_setting:aloha:joint conveyor_sorting:aloha:joint table_setting:panda:ee_delta
"""

from __future__ import annotations

import argparse
import time


def main(argv: list[str] | None = None) -> int:
    import gymnasium as gym

    import sim_tasks.envs as envs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="+", help="task:embodiment:mode")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    for case in a.cases:
        task, emb, mode = case.split(":")
        t0 = time.perf_counter()
        ref = envs.run_episode(
            envs.WatchdogEnv(task, embodiment=emb), envs.ExpertPolicy(), seed=a.seed
        )
        env = envs.WatchdogEnv(task, embodiment=emb, action_mode=mode)
        ep = envs.run_episode(env, envs.ExpertPolicy(), seed=a.seed)
        inside = "-"
        if mode == "joint":
            box = env.action_space
            assert isinstance(box, gym.spaces.Box)
            inside = str(bool(((ref.actions >= box.low) & (ref.actions <= box.high)).all()))
        grasps = sorted(e["obj"] for e in ep.meta["events"] if e["event"] == "grasp")
        print(
            f"{task} {emb} {mode}: frames {ref.T} / {ep.T}, same digest "
            f"{ref.digest() == ep.digest()}, success {ep.meta['success']}, grasps {grasps}, "
            f"recorded targets inside the box {inside} ({time.perf_counter() - t0:.1f} s)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
