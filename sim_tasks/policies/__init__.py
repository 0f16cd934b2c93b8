"""Behaviour-cloning policies over (tracks, proprioception) -> action chunks (issue #19 item 4).

Two policy families, trained on the nominal demonstrations of a dataset (its ``train`` split,
the scripted expert's episodes) and run in the loop of :mod:`sim_tasks.envs`:

* ``mlp``: a plain MLP regressing the next ``chunk`` frame-rate actions (mean squared error on
  standardised actions), the cheap option;
* ``flow``: a conditional flow-matching policy over the same action chunks (Lipman et al.,
  rectified-flow path x_t = (1 - t) x_0 + t x_1 with x_0 ~ N(0, I), velocity target x_1 - x_0,
  10 Euler steps at inference), the generative family FAIL-Detect and Sentinel monitor.

Input features of frame ``t`` (:func:`frame_features`): the C entity tracks divided by the image
size (W, H), their validity, the proprioception (palm xyz, yaw, opening, holding) and the time
``t / fps`` in seconds (``features="full"``; ``"objects"`` and ``"state"`` leave out the hand or
the clock, see :func:`frame_features`); standardised with the training mean and standard
deviation. ``features="task"`` is the other family: privileged task state (the next object's
pose, its target, the task check's progress) in the hand's frame, commands relative to the
hand at the control rate, trained from the state-feedback expert
(:mod:`sim_tasks.policies.task`, :mod:`sim_tasks.policies.feedback`). Targets:
``actions[t + 1 : t + 1 + chunk]`` (the Episode's ``actions`` at frame t is the command applied
just before it, so frame t's observation is followed by ``actions[t + 1]``), padded with the last
action, standardised per dimension (absolute world commands).

In the loop (:class:`BCPolicy` as ``policy(obs, info)``) the policy predicts a chunk at a
recorded frame and executes its first ``replan`` actions, one per frame, before it predicts the
next (``replan = 1``: receding horizon, re-planned every frame; ``replan = chunk``: the whole
chunk open loop, as ACT and Diffusion Policy execute theirs), optionally averaging the
overlapping predictions (``ensemble``, temporal ensembling, with ``replan = 1``). Between
frames the command moves linearly from the last one to the frame's action over the frame's
control steps; the gripper's grasp rule turns the commanded opening into grasps
(``sim_tasks.controller.apply_command``). DAgger from the scripted expert:
:mod:`sim_tasks.policies.dagger`; Sentinel's STAC score of the flow policy:
:mod:`sim_tasks.policies.stac`. Executing chunks matters in closed loop: re-planned
every frame, a policy that sees its hand's pose mostly predicts "stay near it" for the next
frame (the copycat shortcut: the next command is nearly the current pose), and freezes; a
chunk's later actions reach further, so executing them moves on (docs/gym.md, *Measured*).

Training runs on the CPU, deterministically from ``seed`` (a private torch RNG, a fixed batch
order from numpy's ``default_rng(seed)``; no global seeding). A policy is saved as
``policy.json`` (configuration, normalisation statistics, training record) and
``weights.safetensors`` (no pickle).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.core.params import PolicyRecord, PolicyStats, validate
from watchdog.io.atomic import atomic_path, atomic_write_json
from watchdog.io.dataset import write_split

from ..outcome import outcome

KINDS = ("mlp", "flow")
FEATURES = ("full", "objects", "state", "task")
SCHEMA = "robot-watchdog/bc-policy"
FLOW_STEPS = 10  # Euler steps of the flow-matching sampler

__all__ = [
    "FEATURES",
    "KINDS",
    "BCPolicy",
    "PolicyConfig",
    "evaluate_policy",
    "frame_features",
    "generate_natural",
    "train_policy",
]


def frame_features(
    tracks: np.ndarray,
    valid: np.ndarray,
    proprio: np.ndarray,
    t_s: np.ndarray,
    size: Sequence[int],
    features: str = "full",
) -> np.ndarray:
    """Raw (unstandardised) policy inputs.

    ``features="full"``: every entity's track and validity, the whole proprioception and the
    time. ``"objects"``: the objects' tracks and validity (the gripper's, the last entity, left
    out), the holding flag and the time: no input tells the policy where its own hand is, so it
    cannot copy it (the "copycat" shortcut of behaviour cloning with proprioception, where the
    next command is mostly the current hand pose and a closed-loop policy freezes in place).
    ``"state"``: ``full`` without the time: the phase must be read off the scene (where the hand
    is, what it holds, which objects are placed), not off the expert's clock, which a policy
    that lags behind the schedule would otherwise follow into closing on nothing.

    Shapes:
        tracks (..., C, 2) pixels, valid (..., C), proprio (..., 6), t_s (...,) seconds
        -> (..., 3C + 7) (full), (..., 3(C - 1) + 2) (objects) or (..., 3C + 6) (state)
    """
    if features not in FEATURES or features == "task":
        raise ConfigError(
            f"policy features {features!r}: frame features are one of full, objects, state "
            "(task features come from the simulator: sim_tasks.policies.task)"
        )
    H, W = size
    xy = np.asarray(tracks, np.float64) / np.array([W, H], np.float64)
    v = np.asarray(valid, np.float64)
    pr = np.asarray(proprio, np.float64)
    if features == "objects":
        xy, v, pr = xy[..., :-1, :], v[..., :-1], pr[..., 5:6]
    lead = xy.shape[:-2]
    parts = [xy.reshape(*lead, -1), v.reshape(*lead, -1), pr]
    if features != "state":
        parts.append(np.broadcast_to(np.asarray(t_s, np.float64)[..., None], (*lead, 1)))
    return np.concatenate(parts, axis=-1)


def _targets(actions: np.ndarray, chunk: int) -> np.ndarray:
    """(T, 5) actions -> (T, chunk, 5): actions[t+1 : t+1+chunk], padded with the last one."""
    T = len(actions)
    idx = np.minimum(np.arange(T)[:, None] + 1 + np.arange(chunk)[None], T - 1)  # (T, chunk)
    return actions[idx]


@dataclasses.dataclass
class PolicyConfig:
    """What a policy is (saved in ``policy.json``)."""

    task: str
    kind: str = "mlp"
    chunk: int = 4
    hidden: int = 256
    layers: int = 3
    steps: int = 3000
    batch: int = 256
    lr: float = 1e-3
    seed: int = 0
    image_size: tuple[int, int] = (256, 256)
    fps: float = 15.0
    n_entities: int = 0
    features: str = "full"
    ensemble: float | None = None
    replan: int = 1

    def check(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"policy kind {self.kind!r}: choose one of {', '.join(KINDS)}")
        if self.features not in FEATURES:
            raise ConfigError(
                f"policy features {self.features!r}: choose one of {', '.join(FEATURES)}"
            )
        for name in ("chunk", "hidden", "layers", "steps", "batch"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"policy {name} must be an integer >= 1, got {v!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"policy lr must be > 0, got {self.lr!r}")
        m = self.ensemble
        if m is not None and not (math.isfinite(m) and m >= 0):
            raise ConfigError(f"policy ensemble must be >= 0 (or None: off), got {m!r}")
        r = self.replan
        if isinstance(r, bool) or not isinstance(r, int) or not 1 <= r <= self.chunk:
            raise ConfigError(f"policy replan must be an integer in [1, chunk], got {r!r}")
        if r > 1 and m is not None:
            raise ConfigError("policy: temporal ensembling re-plans every frame (replan 1)")
        if self.features == "task" and m is not None:
            raise ConfigError("policy: temporal ensembling is not implemented for task features")


def _net(cfg: PolicyConfig, n_in: int) -> Any:
    import torch.nn as nn

    n_out = cfg.chunk * 5
    extra = n_out + 1 if cfg.kind == "flow" else 0  # flow: (features, x_t, t) -> velocity
    dims = [n_in + extra] + [cfg.hidden] * (cfg.layers - 1)
    mods: list[Any] = []
    for a, b in itertools.pairwise(dims):
        mods += [nn.Linear(a, b), nn.SiLU()]
    mods.append(nn.Linear(dims[-1], n_out))
    return nn.Sequential(*mods).double()


class BCPolicy:
    """A trained behaviour-cloning policy (see module docstring).

    Attributes:
        config: Its :class:`PolicyConfig`.
        stats: ``x_mean``, ``x_std`` (3C + 7,), ``y_mean``, ``y_std`` (5,).
        record: The training record (demos, samples, seconds, final loss, data path).
    """

    def __init__(
        self, config: PolicyConfig, net: Any, stats: dict[str, np.ndarray], record: dict[str, Any]
    ) -> None:
        self.config, self.net, self.stats, self.record = config, net, stats, record
        self.env: Any = None  # features="task": the environment it reads the task state from
        self.reset()

    def bind(self, env: Any) -> BCPolicy:
        """Act in ``env`` (needed by ``features="task"``, which reads the simulator's state)."""
        self.env = env
        return self

    # ----------------------------------------------------------------- inference
    def reset(self, seed: int = 0) -> None:
        """Start an episode (the flow sampler's noise is drawn from ``seed``)."""
        self._rng = np.random.default_rng([int(self.config.seed), int(seed)])
        self._prev: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        self._k = 0
        self._n = 1
        self._chunks: list[np.ndarray] = []  # the last `chunk` predictions (ensembling)
        self._plan: np.ndarray | None = None  # the chunk being executed, and its age (frames)
        self._age = 0
        self._anchor = np.zeros(4)  # features="task": hand x, y, z, yaw when it was predicted

    def predict_chunk(self, features: np.ndarray) -> np.ndarray:
        """(chunk, 5) actions from raw (3C + 7,) features."""
        import torch

        cfg, s = self.config, self.stats
        x = (np.asarray(features, np.float64) - s["x_mean"]) / s["x_std"]
        xt = torch.from_numpy(x[None])
        with torch.no_grad():
            if cfg.kind == "mlp":
                y = self.net(xt)[0].numpy()
            else:
                z = torch.from_numpy(self._rng.standard_normal((1, cfg.chunk * 5)))
                for i in range(FLOW_STEPS):
                    t = torch.full((1, 1), i / FLOW_STEPS, dtype=torch.float64)
                    z = z + self.net(torch.cat([xt, z, t], dim=1)) / FLOW_STEPS
                y = z[0].numpy()
        # absolute targets: palm-relative ones were tried and integrate their errors into a
        # runaway drift in closed loop (the hand trails the mocap target)
        return y.reshape(cfg.chunk, 5) * s["y_std"] + s["y_mean"]

    def _next_goal(self, chunk: np.ndarray) -> np.ndarray:
        """(5,) the command for the next frame from this frame's (chunk, 5) prediction.

        Without ensembling its first action (receding horizon). With ``ensemble = m``
        (temporal ensembling, Zhao et al. 2023, ACT): the mean of every stored chunk's
        prediction for the next frame, the one made ``j`` frames ago weighted ``exp(-m j)``
        (ACT weights the oldest most; here the newest, so the policy still reacts within a
        frame, and m = 0 is the plain mean).
        """
        m = self.config.ensemble
        if m is None:
            return chunk[0]
        self._chunks = [*self._chunks[-(len(chunk) - 1) :], chunk] if len(chunk) > 1 else [chunk]
        preds = np.stack([c[j] for j, c in enumerate(reversed(self._chunks))])  # (J, 5)
        w = np.exp(-m * np.arange(len(preds)))
        return (w[:, None] * preds).sum(0) / w.sum()

    def set_command(self, action: np.ndarray) -> None:
        """Note that ``action`` ran instead of the policy's command (an expert took over)."""
        self._prev = np.asarray(action, np.float64).copy()

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        """(5,) the command for this control step."""
        if self.config.features == "task":
            return _task.act_task(self, info)
        if self._prev is None:
            self._prev = np.asarray(obs["proprio"][:5], np.float64).copy()
            self._prev[4] = 0.0  # start like the expert: fingers commanded closed at home
        if info["recorded"] or self._goal is None:
            f = frame_features(
                obs["tracks"], obs["valid"], obs["proprio"], info["frame"] / self.config.fps,
                self.config.image_size, self.config.features,
            )  # fmt: skip
            self._start = self._prev
            if self._plan is None or self._age + 1 >= self.config.replan:
                self._plan, self._age = self.predict_chunk(f), 0
                self._goal = self._next_goal(self._plan)
            else:  # executing the chunk open loop (ACT / diffusion-policy style)
                self._age += 1
                self._goal = self._plan[self._age]
            self._k = 0
            self._n = max(1, round(1.0 / (self.config.fps * info.get("control_dt", 1 / 60))))
        self._k = min(self._k + 1, self._n)
        a = self._start + (self._goal - self._start) * (self._k / self._n)
        self._prev = a
        return a

    # ----------------------------------------------------------------- persistence
    def save(self, out: str | Path) -> Path:
        """Write ``policy.json`` and ``weights.safetensors`` under ``out``."""
        from safetensors.torch import save_file

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().contiguous() for k, v in self.net.state_dict().items()}
        with atomic_path(out / "weights.safetensors") as tmp:
            save_file(state, str(tmp))
        cfg = dataclasses.asdict(self.config)
        cfg["image_size"] = list(self.config.image_size)
        atomic_write_json(
            out / "policy.json",
            {
                "schema": SCHEMA,
                "config": cfg,
                "stats": {k: v.tolist() for k, v in self.stats.items()},
                "record": self.record,
            },
        )
        return out

    @classmethod
    def load(cls, path: str | Path) -> BCPolicy:
        """Read a saved policy; a bad directory raises one DatasetError naming it."""
        from safetensors.torch import load_file

        p = Path(path)
        f = p / "policy.json"
        try:
            d = json.loads(f.read_text())
            if isinstance(d, dict) and d.get("schema") != SCHEMA:
                raise DatasetError(f"{p}: not a robot-watchdog policy (schema {d.get('schema')!r})")
            cfg, stats = _read_record(f, d)
            net = _net(cfg, len(stats["x_mean"]))
            net.load_state_dict(load_file(str(p / "weights.safetensors")))
        except DatasetError:
            raise
        except (OSError, KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise DatasetError(
                f"{p}: cannot read the policy ({type(exc).__name__}: {exc})"
            ) from None
        return cls(cfg, net, stats, d.get("record", {}))


def _read_record(f: Path, d: Any) -> tuple[PolicyConfig, dict[str, np.ndarray]]:
    """The config and statistics of ``policy.json`` (``f``, parsed as ``d``), their fields typed
    by :class:`~watchdog.core.params.PolicyRecord`, ``PolicyConfig`` and
    :class:`~watchdog.core.params.PolicyStats` (one DatasetError line naming the file and field)."""
    d = validate(PolicyRecord, d, str(f), what="field", allow_extra=True, error=DatasetError)
    c = validate(PolicyConfig, d["config"], f"{f} config", what="field", error=DatasetError)
    if "image_size" in c:
        c["image_size"] = tuple(c["image_size"])
    stats = validate(
        PolicyStats, d["stats"], f"{f} stats", what="field", allow_extra=True, error=DatasetError
    )
    return PolicyConfig(**c), {k: np.asarray(v, np.float64) for k, v in stats.items()}


# ----------------------------------------------------------------------------- training
def _dataset(
    episodes: Sequence[Episode], chunk: int, features: str = "full"
) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for ep in episodes:
        if ep.actions is None or ep.proprio is None:
            raise DatasetError(f"episode {ep.episode_id}: no actions/proprio to imitate")
        t_s = np.arange(ep.T) / ep.fps
        xs.append(frame_features(ep.positions, ep.valid, ep.proprio, t_s, ep.image_size, features))
        ys.append(_targets(np.asarray(ep.actions, np.float64), chunk).reshape(ep.T, -1))
    return np.concatenate(xs), np.concatenate(ys)


def _scale(std: np.ndarray) -> np.ndarray:
    """Standardisation scale: a (near) constant feature keeps scale 1. A validity flag that is
    always 1 in the demonstrations would otherwise turn one missed detection in the loop into a
    feature of -1e6."""
    return np.where(std < 1e-3, 1.0, std)


def train_policy(
    episodes: Sequence[Episode], config: PolicyConfig, data: str | None = None
) -> BCPolicy:
    """Fit a BC policy on nominal demonstrations (deterministic given ``config.seed``).

    Shapes:
        samples: one per frame of every episode; x (N, 3C + 7), y (N, chunk * 5).
    """
    import torch

    if config.features == "task":  # demonstrations re-run by the feedback expert
        return _task.train_task_policy(episodes, config, data=data)
    eps = check_demos(episodes, config, data)
    t0 = time.perf_counter()
    x, y = _dataset(eps, config.chunk, config.features)
    net, stats, losses = fit_arrays(x, y, config)
    record = {
        "data": data,
        "demos": len(eps),
        "samples": len(x),
        "seconds": time.perf_counter() - t0,
        "final_loss": float(np.mean(losses[-50:])),
        "torch_threads": torch.get_num_threads(),
    }
    return BCPolicy(config, net.eval(), stats, record)


def check_demos(
    episodes: Sequence[Episode], config: PolicyConfig, data: str | None = None
) -> list[Episode]:
    """The nominal demonstrations of ``episodes``; sets ``config``'s image size, fps and C."""
    config.check()
    eps = [ep for ep in episodes if ep.failure in (None, "nominal")]
    if not eps:
        raise DatasetError(f"{data or 'episodes'}: no nominal demonstrations to imitate")
    if any(ep.task != config.task for ep in eps):
        raise DatasetError(
            f"{data or 'episodes'}: demonstrations of another task than {config.task!r}"
        )
    config.image_size = tuple(int(v) for v in eps[0].image_size)  # type: ignore[assignment]
    config.fps = float(eps[0].fps)
    config.n_entities = eps[0].C
    if any(ep.image_size != eps[0].image_size or ep.fps != eps[0].fps for ep in eps):
        raise DatasetError(f"{data or 'episodes'}: demonstrations differ in image size or fps")
    return eps


def fit_arrays(
    x: np.ndarray, y: np.ndarray, config: PolicyConfig
) -> tuple[Any, dict[str, np.ndarray], list[float]]:
    """Fit the policy network on raw samples (deterministic given ``config.seed``).

    Shapes:
        x (N, F) raw features, y (N, chunk * 5) raw action chunks -> (net, stats, losses)
    """
    import torch

    y5 = y.reshape(len(y), config.chunk, 5)
    stats = {
        "x_mean": x.mean(0),
        "x_std": _scale(x.std(0)),
        "y_mean": y5.reshape(-1, 5).mean(0),
        "y_std": _scale(y5.reshape(-1, 5).std(0)),
    }
    xn = torch.from_numpy((x - stats["x_mean"]) / stats["x_std"])
    yn = torch.from_numpy(((y5 - stats["y_mean"]) / stats["y_std"]).reshape(len(y), -1))
    rng = np.random.default_rng(config.seed)
    with torch.random.fork_rng(devices=[]):  # private init RNG: no global seeding leaks out
        torch.manual_seed(config.seed)
        net = _net(config, x.shape[1])
        gen = torch.Generator().manual_seed(config.seed)
        opt = torch.optim.Adam(net.parameters(), lr=config.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.steps)
        losses: list[float] = []
        for _ in range(config.steps):
            idx = torch.from_numpy(rng.integers(0, len(xn), size=min(config.batch, len(xn))))
            loss = _loss(net, config, xn[idx], yn[idx], gen)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
    return net.eval(), stats, losses


def _loss(net: Any, config: PolicyConfig, xb: Any, yb: Any, gen: Any) -> Any:
    """MSE (mlp) or the flow-matching velocity loss (flow) of one batch."""
    import torch

    if config.kind == "mlp":
        return ((net(xb) - yb) ** 2).mean()
    z0 = torch.randn(yb.shape, generator=gen, dtype=torch.float64)
    t = torch.rand((len(yb), 1), generator=gen, dtype=torch.float64)
    zt = (1 - t) * z0 + t * yb
    return ((net(torch.cat([xb, zt, t], 1)) - (yb - z0)) ** 2).mean()


# ----------------------------------------------------------------------------- evaluation
def evaluate_policy(
    policy: Any,
    task: str,
    seeds: Sequence[int],
    *,
    image_size: Sequence[int],
    fps: float,
    keep: list[Episode] | None = None,
    env: Any = None,
) -> dict[str, Any]:
    """Roll ``policy(obs, info)`` out on scene seeds; success = the generator's task check.

    Args:
        env: The environment to roll out in (e.g. under the stress distribution,
            :class:`failure_injectors.stress.Stress`); None: the task's plain
            :class:`~sim_tasks.envs.WatchdogEnv` at ``image_size`` and ``fps``. Closed at the end.
        keep: If given, each rollout's Episode is appended here, labelled with its natural
            failure (``failure`` = the mode, ``onset_step``, labels 1 from the onset on).

    Returns:
        ``success_rate``, ``objects_placed_rate`` (mean fraction of objects at their goal),
        ``grasps_per_episode``, ``natural_failures`` (episodes per natural failure mode,
        :func:`sim_tasks.envs.natural_failure`), ``episodes``, per-episode ``results`` (seed,
        success, final-state and order checks, frames, grasps, natural failure mode and onset)
        and ``seconds``.
    """
    from collections import Counter

    import sim_tasks.envs as envs  # gymnasium, only for rollouts

    if env is None:
        env = envs.WatchdogEnv(task, image_size=tuple(image_size), fps=fps)
    u = env.unwrapped  # the WatchdogEnv under any wrappers
    if hasattr(policy, "bind"):
        policy.bind(env)  # task-state policies and the feedback expert read the simulator
    results = []
    t0 = time.perf_counter()
    for s in seeds:
        if hasattr(policy, "reset"):
            policy.reset(int(s))
        obs, info = env.reset(seed=int(s))
        while True:
            obs, _, term, trunc, info = env.step(policy(obs, info))
            if term or trunc:
                break
        ep = u.episode
        assert u.sim is not None
        out = outcome(u.scene, ep, u.sim.plan)
        natural = envs.natural_failure(ep, u.sim.plan, out)
        results.append(
            {
                "seed": int(s),
                "success": bool(out["task_success"]),
                "final_state_ok": bool(out["final_state_ok"]),
                "order_ok": out["order_ok"],
                "breakdown": out["breakdown"],
                "frames": ep.T,
                "grasps": sum(e["event"] == "grasp" for e in ep.meta["events"]),
                "natural_failure": natural["mode"],
                "onset_step": natural["onset_step"],
            }
        )
        if keep is not None:
            keep.append(_labelled(ep, out, natural))
    env.close()
    n = len(results)
    return {
        "task": task,
        "episodes": n,
        "success_rate": sum(r["success"] for r in results) / n if n else 0.0,
        "objects_placed_rate": (
            float(np.mean([np.mean(list(r["breakdown"].values())) for r in results])) if n else 0.0
        ),
        "natural_failures": dict(Counter(r["natural_failure"] for r in results)),
        "grasps_per_episode": float(np.mean([r["grasps"] for r in results])) if n else 0.0,
        "seconds": time.perf_counter() - t0,
        "results": results,
    }


def _labelled(ep: Episode, out: dict[str, Any], natural: dict[str, Any]) -> Episode:
    meta = dict(ep.meta)
    meta["outcome"] = out
    meta["natural"] = natural
    meta["injection"] = None
    onset = natural["onset_step"]
    if onset is None:
        return ep.replace(meta=meta)
    labels = (np.arange(ep.T) >= onset).astype(np.int8)
    return ep.replace(meta=meta, failure=natural["mode"], onset_step=int(onset), labels=labels)


def generate_natural(
    policy: BCPolicy,
    out: str | Path,
    seeds: Sequence[int],
    *,
    overwrite: bool = False,
    env: Any = None,
    distribution: str = "nominal",
) -> dict[str, Any]:
    """A natural-failure dataset: the policy's rollouts, labelled by the event rules.

    Writes ``out/test.h5`` (every rollout; ``failure`` = its natural mode, labels from the
    onset) and ``out/manifest.json`` (per-mode counts, one row per episode with mode, onset,
    seed and digest, the policy and its evaluation summary).
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ConfigError(f"{out}: output directory exists and is not empty; pass --overwrite")
    cfg = policy.config
    eps: list[Episode] = []
    res = evaluate_policy(
        policy, cfg.task, seeds, image_size=cfg.image_size, fps=cfg.fps, keep=eps, env=env
    )
    eps = [ep.replace(episode_id=f"test-{i:04d}-{ep.failure}") for i, ep in enumerate(eps)]
    write_split(
        out / "test.h5",
        eps,
        meta={"task": cfg.task, "split": "test", "generator": "watchdog policy generate"},
    )
    rows = [
        {
            "split": "test",
            "index": i,
            "episode_id": ep.episode_id,
            "mode": ep.failure,
            "onset_step": ep.onset_step,
            "seed": ep.seed,
            "T": ep.T,
            "sha256": ep.digest(),
            "natural_events": ep.meta["natural"]["events"],
        }
        for i, ep in enumerate(eps)
    ]
    summary = {k: v for k, v in res.items() if k != "results"}
    manifest = {
        "schema": "robot-watchdog/natural-manifest",
        "task": cfg.task,
        "policy": dataclasses.asdict(cfg) | {"image_size": list(cfg.image_size)},
        "distribution": distribution,
        "modes": summary["natural_failures"],
        "evaluation": summary,
        "episodes": rows,
    }
    atomic_write_json(out / "manifest.json", manifest)
    return {"out": str(out), **summary}


# Last: the task-state policies build on the definitions above (``from . import BCPolicy, ...``),
# so importing them at the top would be circular; they load nothing heavy, so not in a function.
from . import task as _task  # noqa: E402
