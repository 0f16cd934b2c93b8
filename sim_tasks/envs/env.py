"""``WatchdogEnv``: a Gymnasium environment around one scene's :class:`~sim_tasks.rollout.Simulation`.

One environment step is one 60 Hz control step of the rollout loop (the same code
:func:`~sim_tasks.rollout.rollout` runs), so an environment driven by
:class:`~sim_tasks.envs.expert.ExpertPolicy` records exactly the Episode ``rollout`` returns
(issue #19). The camera runs at the recording rate: the tracks of the observation are those of
the last recorded frame (``info["recorded"]`` is True on the steps that record one), while the
proprioception is read every step.

Spaces (C entities, objects first, the gripper last; (H, W) the camera image)::

    observation  Dict
      tracks   Box(-0.5, [W-0.5, H-0.5], (C, 2), float64)  pixel centroids of the last frame,
               causally forward-filled (an invalid entity holds its last valid position, 0
               before its first): exactly what ``rollout(on_record=...)`` sees
      valid    MultiBinary(C)          entity observed in that frame (projects inside the image,
               or its mask has >= 4 pixels with ``perception="mask"``)
      proprio  Box(-inf, inf, (P,))    the robot's own state, the Episode's ``proprio``: for the
               mocap gripper (P = 6) palm x, y, z (m), palm yaw (rad), finger opening (m),
               holding flag; for an arm its joint positions (``embodiment=``)
      image    Box(0, 255, (H, W, 3), uint8)   with ``images=True``: the last frame's RGB
    action   (``action_mode="ee"``, the default) Box((5,), float64): end-effector target x, y,
             z (m, world), yaw (rad), total finger opening command (m); the mocap gripper's
             pose, the arms' IK target. A command opening below ``GRASP_CLOSE_BELOW`` (1 cm)
             closes the fingers and welds an object both fingers touch; a wider one releases
             it (:func:`sim_tasks.controller.apply_command`). Actions are clipped to the box
             (x, y in [-1, 1] m, z in [0, 1] m, yaw in [-4 pi, 4 pi], opening in [0, 0.2] m);
             the expert's always lie inside it. ``action_mode="ee_delta"``: a bounded (5,) step
             (dx, dy, dz, dyaw, opening) of the commanded target; ``"joint"``: the robot's own
             joint targets (the Episode's ``actions`` layout), written to the actuators with no
             IK (:mod:`sim_tasks.envs.actions`)

``terminated`` is True when the scripted plan's schedule is over and the scene has settled
(``scene.settle_s``), as in ``rollout``; ``truncated`` at ``scene.max_duration_s``, at
``max_frames`` or on a safe stop (:meth:`WatchdogEnv.safe_stop`). The reward is sparse: 1 on
the last step when every object reached its goal, else 0.

``info`` (every step): ``step``, ``frame`` (index of the last recorded frame), ``recorded``
(this step recorded it), ``time``, ``control_dt``,
``phase`` (the scripted controller's phase, which runs alongside whoever acts: ``task_index``,
``obj``, ``name``, ``step``, ``holding``), ``expert_action`` (the expert's command for the
next step in the env's action mode: what :class:`~sim_tasks.envs.expert.ExpertPolicy` returns),
``expert_ee_action`` (the same as the (5,) end-effector command), ``world_positions`` (C, 3)
and ``quaternions`` (C, 4) (ground-truth poses, wxyz), ``success_breakdown`` and ``success``
(the task check of the current state). On the last step :attr:`WatchdogEnv.episode` holds the
recorded Episode. :class:`~failure_injectors.wrappers.InjectFailure`
adds ``label``, ``onset_step`` and ``failure``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import make_scene
from ..controller import GRASP_CLOSE_BELOW
from ..embodiments import EMBODIMENTS as _REGISTRY
from ..errors import SimError
from ..mjcf import SceneVariation, merge_variations
from ..rollout import PlanHook, Simulation, StepCallback, _renderer
from ..scene import Scene
from .actions import (
    ACTION_MODES,
    DELTA_HIGH,
    DELTA_LOW,
    EE_HIGH,
    EE_LOW,
    JointActions,
    check_action_mode,
    joint_actions,
)

#: registered robots (sim_tasks.embodiments), plus the pre-issue-18 name of the mocap gripper
EMBODIMENTS = (*_REGISTRY, "mocap_gripper")
_ALIASES = {"mocap_gripper": "gripper"}
PERCEPTION = ("projection", "mask")
# action bounds of "ee": a box around both scenes' workspaces (the expert's commands stay inside)
_ACTION_LOW = EE_LOW
_ACTION_HIGH = EE_HIGH

__all__ = ["ACTION_MODES", "EMBODIMENTS", "GRASP_CLOSE_BELOW", "WatchdogEnv", "unwrapped_env"]


class WatchdogEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """A simulated manipulation task as a Gymnasium environment (see module docstring).

    Args:
        task: ``table_setting`` or ``conveyor_sorting``.
        embodiment: The robot (:data:`sim_tasks.EMBODIMENTS`; ``"mocap_gripper"`` is the old
            name of ``"gripper"``). ``proprio`` is the robot's own (P,) state; the action
            depends on ``action_mode``.
        camera: The view the tracks and ``render()`` come from (:meth:`Scene.views`: ``main``,
            the default, or e.g. ``front``, ``wrist``, ALOHA's ``left_wrist``).
        image_size: (H, W) of the camera image.
        fps: Recording (camera) rate; None for the scene's.
        perception: ``"projection"`` (camera projection of the true positions) or ``"mask"``
            (segmentation-mask centroids of rendered frames).
        images: Add the last frame's RGB to the observation (renders every frame).
        variation: Benign model changes (a :class:`~sim_tasks.SceneVariation`).
        max_frames: End (truncate) the episode after this many recorded frames.
        render_mode: None or ``"rgb_array"`` (``render()`` returns the current (H, W, 3) view).
        action_mode: ``"ee"`` (the (5,) absolute end-effector command, the default),
            ``"ee_delta"`` (a bounded (5,) step of it) or ``"joint"`` (the robot's own joint
            targets, ``meta["action_names"]``); see :mod:`sim_tasks.envs.actions`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012 (gymnasium's)

    def __init__(
        self,
        task: str = "table_setting",
        *,
        embodiment: str = "gripper",
        camera: str | None = None,
        image_size: Sequence[int] = (256, 256),
        fps: float | None = None,
        perception: str = "projection",
        images: bool = False,
        variation: SceneVariation | None = None,
        max_frames: int | None = None,
        render_mode: str | None = None,
        action_mode: str = "ee",
    ) -> None:
        self.action_mode = check_action_mode(action_mode)
        if embodiment not in EMBODIMENTS:
            raise SimError(f"embodiment {embodiment!r}: choose one of {', '.join(EMBODIMENTS)}")
        if perception not in PERCEPTION:
            raise SimError(f"perception {perception!r}: choose one of {', '.join(PERCEPTION)}")
        if render_mode not in (None, "rgb_array"):
            raise SimError(f"render_mode {render_mode!r}: choose None or 'rgb_array'")
        self.task = task
        self.embodiment = _ALIASES.get(embodiment, embodiment)
        self.base_scene: Scene = make_scene(task, embodiment=self.embodiment)
        self.camera = self.base_scene.camera_name if camera is None else camera
        self.base_scene.view_camera(self.camera)  # one line naming the views for a bad name
        H, W = (int(v) for v in image_size)
        self.image_size = (H, W)
        self.fps = float(self.base_scene.default_fps if fps is None else fps)
        self.perception = perception
        self.images = bool(images)
        self.variation = variation
        self.max_frames = max_frames
        self.render_mode = render_mode
        names = self.base_scene.entity_names
        C = len(names)
        self.entity_names: tuple[str, ...] = tuple(names)
        self.entity_classes = np.asarray(self.base_scene.entity_classes)
        obs: dict[str, spaces.Space[Any]] = {
            "tracks": spaces.Box(
                low=np.full((C, 2), -0.5),
                high=np.tile([W - 0.5, H - 0.5], (C, 1)),
                dtype=np.float64,
            ),
            "valid": spaces.MultiBinary(C),
            "proprio": spaces.Box(
                -np.inf, np.inf, (len(self.base_scene.embodiment.proprio_names),), np.float64
            ),
        }
        if self.images:
            obs["image"] = spaces.Box(0, 255, (H, W, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)  # type: ignore[assignment]
        #: joint-target adapter ("joint" mode on an arm; None: the 5-D end-effector command)
        self.joints: JointActions | None = None
        if self.action_mode == "joint":
            self.joints = joint_actions(self.base_scene.gripper)
        if self.joints is not None:
            low, high = self.joints.low, self.joints.high
        elif self.action_mode == "ee_delta":
            low, high = DELTA_LOW, DELTA_HIGH
        else:  # "ee", and "joint" on the mocap gripper (its actuated DOF are the mocap ones)
            low, high = _ACTION_LOW, _ACTION_HIGH
        self._low, self._high = low.copy(), high.copy()
        self.action_space = spaces.Box(low.copy(), high.copy(), dtype=np.float64)
        #: "ee_delta": the current commanded end-effector target (5,)
        self.target: np.ndarray | None = None
        self._target_arm: str | None = None
        self._expert: tuple[int, int, np.ndarray | None] | None = None  # (sim id, step, action)
        self.sim: Simulation | None = None
        self.episode: Any = None  # the last finished Episode
        self._plan_hook: PlanHook | None = None
        self._callbacks: tuple[StepCallback, ...] = ()
        self._hook_variation: SceneVariation | None = None
        self._rgb: np.ndarray | None = None
        #: ``fn(episode) -> episode`` applied, in order, when an episode is finished (wrappers
        #: label or annotate it there, whichever of them ended it)
        self.finish_hooks: list[Any] = []
        #: ``fn(episode)`` called with the finished, hooked Episode (recorders)
        self.episode_listeners: list[Any] = []

    # ----------------------------------------------------------------- hooks (wrappers)
    def set_hooks(
        self,
        plan_hook: PlanHook | None = None,
        step_callbacks: Sequence[StepCallback] = (),
        variation: SceneVariation | None = None,
    ) -> None:
        """Rollout hooks for the next :meth:`reset` (how :class:`failure_injectors.wrappers.InjectFailure` injects)."""
        self._plan_hook = plan_hook
        self._callbacks = tuple(step_callbacks)
        self._hook_variation = variation

    @property
    def scene(self) -> Scene:
        """The scene of the current episode (the base scene before the first reset)."""
        return self.base_scene if self.sim is None else self.sim.scene

    def scene_for(self, variation: SceneVariation | None = None) -> Scene:
        """The base scene built with the env's variation and ``variation`` (cached)."""
        variations = [v for v in (self.variation, variation) if v is not None]
        if not variations:
            return self.base_scene
        if len(variations) == 1:
            return self.base_scene.with_variation(variations[0])
        return self.base_scene.with_variation(merge_variations(variations))

    # ----------------------------------------------------------------- gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Draw the scene from ``scene_rng(seed)`` exactly as ``rollout(scene, seed)`` does.

        Without a seed the scene seed is drawn from the env's ``np_random``.
        """
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        if self.sim is not None:
            self.sim.close()
        self.episode = None
        self._rgb = None
        render = self.images or self.perception == "mask"
        scene = self.scene_for(self._hook_variation)
        self.sim = Simulation(
            scene,
            int(seed),
            render=render,
            image_size=self.image_size,
            fps=self.fps,
            plan_hook=self._plan_hook,
            step_callbacks=self._callbacks,
            max_frames=self.max_frames,
            on_frame=self._keep_rgb if self.images else None,
            episode_id=(options or {}).get("episode_id"),
            track_camera=None if self.camera == self.base_scene.camera_name else self.camera,
        )
        self._expert = None
        hand = self.sim.scene.gripper
        self.target = np.array([*hand.position, hand.yaw, hand.opening], dtype=np.float64)
        self._target_arm = getattr(hand, "active", None)
        return self._observation(), self._info()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Simulate one control step under ``action`` (see the action space)."""
        sim = self.sim
        if sim is None:
            raise SimError("WatchdogEnv.step: call reset() first")
        a = np.asarray(action, dtype=np.float64)
        n = self._low.shape[0]
        if a.shape != (n,) or not np.isfinite(a).all():
            raise SimError(
                f"WatchdogEnv.step: a {self.action_mode!r} action must be {n} finite numbers, "
                f"got {a!r}"
            )
        # clipped to the action space (the expert's commands lie inside it: unchanged); a
        # learned policy's stray target would otherwise drag the hand off into the void
        a = np.clip(a, self._low, self._high)
        if self.action_mode == "ee_delta":
            self._sync_target()
            assert self.target is not None
            a = np.append(np.clip(self.target[:4] + a[:4], _ACTION_LOW[:4], _ACTION_HIGH[:4]), a[4])
            self.target = a.copy()
        if self.joints is not None:
            self._act_joints(sim, self.joints, a)
        else:
            sim.act(a)
        reward = 0.0
        if sim.finished:
            self._finish()  # records the final state
            reward = float(self.episode.meta["success"])
        terminated = sim.finished and not sim.truncated
        truncated = sim.finished and sim.truncated
        return self._observation(), reward, terminated, truncated, self._info()

    def _act_joints(self, sim: Simulation, joints: JointActions, q: np.ndarray) -> None:
        """One control step under joint targets ``q``: the rollout loop's step with the hand's
        IK command replaced by writing ``q`` (:meth:`JointActions.write`); the grasp rule of
        ``apply_command`` sees the opening ``q`` commands (:meth:`JointActions.rule_opening`)."""
        hand = sim.scene.gripper
        scheduled = getattr(hand, "active", None)
        opening = joints.rule_opening(hand, q)  # ALOHA: may pick the rule's arm
        chosen = getattr(hand, "active", None)

        def command(pos: Any, yaw: float, opening: float) -> None:
            joints.write(hand, q)

        # the loop (sim_tasks.rollout.Simulation.act) calls apply_command(hand, action), which
        # calls hand.command: shadow it on the instance for this one step (no IK runs)
        hand.__dict__["command"] = command
        try:
            sim.act(np.array([0.0, 0.0, 0.0, 0.0, opening]))
        finally:
            del hand.__dict__["command"]
        if getattr(hand, "active", None) == chosen:  # the schedule did not pick another arm
            joints.restore_arm(hand, scheduled)

    def _sync_target(self) -> None:
        """ALOHA, ``"ee_delta"``: restart the target at the newly active arm's pose when the
        schedule hands over (the controller's moves start where that arm is)."""
        assert self.sim is not None and self.target is not None
        hand = self.sim.scene.gripper
        arm = getattr(hand, "active", None)
        if arm != self._target_arm:
            self.target[:4] = [*hand.position, hand.yaw]
            self._target_arm = arm

    def expert_action(self) -> np.ndarray | None:
        """The scripted expert's command for the current step in the env's action mode (None
        once the episode is over); ``info["expert_action"]``.

        ``"ee"``: its (5,) end-effector command; ``"ee_delta"``: the step from :attr:`target`
        to it, clipped to the bounds (opening absolute); ``"joint"``: the joint targets the
        robot's IK gives for it (the IK runs once per step, cached, as ``"ee"`` mode runs it).
        """
        sim = self.sim
        if sim is None or sim.expert_action is None:
            return None
        ee = sim.expert_action
        if self.action_mode == "ee_delta":
            self._sync_target()
            assert self.target is not None
            d = _exact_step(self.target[:4], ee[:4])
            return np.clip(np.append(d, ee[4]), self._low, self._high)
        if self.joints is None:
            return ee.copy()
        key = (id(sim), sim.step)
        if self._expert is None or self._expert[:2] != key:
            hand = sim.scene.gripper
            applied = hand.action()
            hand.command(ee[:3], float(ee[3]), float(ee[4]))  # what apply_command would run
            self._expert = (*key, hand.action())
            # the robot keeps the applied targets until the policy acts (the IK's own state,
            # e.g. the SO-101's yaw flip, goes on as in "ee" mode)
            self.joints.write(hand, applied)
        q = self._expert[2]
        assert q is not None
        return q.copy()

    def safe_stop(self) -> None:
        """End the episode at the last recorded frame (a monitor's alarm)."""
        if self.sim is not None and not self.sim.finished:
            self.sim.stop()
            self._finish()

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """(H, W, 3) uint8 view of the current state from the env's camera."""
        if self.render_mode != "rgb_array":
            return None
        H, W = self.image_size
        r = _renderer(self.scene, H, W, False, self.scene.view_camera(self.camera))
        r.update(self.scene.data)
        return np.array(r.render_rgb(), copy=True)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()

    # ----------------------------------------------------------------- helpers
    def _finish(self) -> None:
        assert self.sim is not None
        ep = self.sim.episode()
        for hook in self.finish_hooks:
            ep = hook(ep)
        self.episode = ep
        for listener in self.episode_listeners:
            listener(ep)

    def _keep_rgb(self, frame: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        self._rgb = np.array(rgb, copy=True)

    def _observation(self) -> dict[str, np.ndarray]:
        sim = self.sim
        assert sim is not None and sim.last_observation is not None
        pos, valid = sim.last_observation
        obs = {
            "tracks": pos.copy(),
            "valid": valid.astype(np.int8),
            "proprio": self.scene.gripper.proprio(),
        }
        if self.images:
            assert self._rgb is not None
            obs["image"] = self._rgb.copy()
        return obs

    def _info(self) -> dict[str, Any]:
        sim = self.sim
        assert sim is not None
        scene = sim.scene
        ph = sim.controller.phase
        bodies = scene.entity_bodies
        breakdown = {k: bool(v) for k, v in scene.success_breakdown().items()}
        expert = self.expert_action()
        ee = sim.expert_action
        return {
            "step": sim.step,
            "frame": sim.n_recorded - 1,  # index of the frame the tracks come from
            "recorded": sim.recorded,
            "time": float(scene.data.time),
            "control_dt": scene.control_dt,
            "phase": {
                "task_index": ph.task_index,
                "obj": ph.obj,
                "name": ph.name,
                "step": ph.step,
                "holding": ph.holding,
            },
            "expert_action": expert,
            "expert_ee_action": None if ee is None else ee.copy(),
            "world_positions": scene.data.xpos[bodies].copy(),
            "quaternions": scene.data.xquat[bodies].copy(),
            "success_breakdown": breakdown,
            "success": all(breakdown.values()),
        }


def _exact_step(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(n,) a step ``d`` with ``start + d == end`` exactly in float64 where one exists.

    ``end - start`` is exact when the two are within a factor 2 of each other (Sterbenz); near
    zero or across a sign change it may round, and ``start + d`` then misses ``end`` by an ulp.
    A few ``nextafter`` moves of ``d`` find the representable step, so the expert's ``"ee_delta"``
    actions land on its ``"ee"`` commands bit for bit (same episodes, same injected onsets).
    """
    d = end - start
    for i in np.flatnonzero(start + d != end):
        for _ in range(4):
            toward = np.inf if start[i] + d[i] < end[i] else -np.inf
            d[i] = np.nextafter(d[i], toward)
            if start[i] + d[i] == end[i]:
                break
    return d


def unwrapped_env(env: gym.Env[Any, Any]) -> WatchdogEnv:
    """The :class:`WatchdogEnv` under a stack of wrappers (what every wrapper of ours edits).

    Raises:
        SimError: The innermost env is not a WatchdogEnv.
    """
    u = env.unwrapped
    if not isinstance(u, WatchdogEnv):
        raise SimError(f"{type(u).__name__} is not a WatchdogEnv")
    return u
