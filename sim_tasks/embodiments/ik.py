"""One shared differential-IK wrapper around mink for the arms (issue 18).

Each control step an arm's :class:`~sim_tasks.embodiments.base.Hand` turns the end-effector
target of the scripted controller into joint targets for its position actuators:

* a :class:`mink.FrameTask` on the end-effector site: position, plus orientation where the arm has
  the degrees of freedom (tool pointing down, yaw about world z);
* a :class:`mink.PostureTask` towards the arm's home posture (resolves redundancy and keeps the
  solution near a comfortable configuration);
* :class:`mink.ConfigurationLimit` (joint ranges) and :class:`mink.VelocityLimit` (rad/s);
* a few QP iterations (daqp) per control step, warm-started from the previous joint target, each
  integrated over the step.

IK runs on a *kinematic copy* of the arm alone (:func:`kinematic_model`: the arm's bodies, joints
and sites, no geoms, meshes or actuators), so its configuration holds only the arm's joints: the
props' free joints never enter the QP, and it costs the same in every scene.

Integrating from the previous *target* (not from the measured joints) makes the targets a
smooth open-loop joint trajectory; the actuators track it, and gravity compensation on the arm
links keeps the tracking error small (the closed-loop errors of NOTES.md were measured without).
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from typing import Any

import daqp
import mink
import numpy as np
from numpy.typing import ArrayLike

from .._gl import mujoco

SOLVER = "daqp"


def kinematic_model(
    spec: Any,
    root: str | None = None,
    pos: ArrayLike = (0.0, 0.0, 0.0),
    quat: ArrayLike = (1.0, 0.0, 0.0, 0.0),
    prefix: str = "arm/",
) -> Any:
    """Compile a geometry-free copy of ``spec`` (an arm's :class:`mujoco.MjSpec`) for IK.

    Geoms, meshes, actuators, equalities and contact exclusions are deleted; a body whose inertia
    came from its geoms gets a tiny explicit one so the model compiles. Joints, bodies and sites keep their names.

    Args:
        spec: The arm's spec (not modified).
        root: If given, only this body's subtree, attached at ``pos`` / ``quat`` (wxyz) in a
            fresh world: the arm where it stands in the scene, so IK targets are world
            coordinates.
        pos, quat: The root's pose in the world.
        prefix: Prefix of the attached names (use the scene's, e.g. ``"so101/"``, so the site
            and joint names match the scene model's).
    """
    s = spec.copy()
    if root is not None:
        world = mujoco.MjSpec()
        frame = world.worldbody.add_frame(
            pos=list(np.asarray(pos, float)), quat=list(np.asarray(quat, float))
        )
        frame.attach_body(s.body(root), prefix, "")
        s = world
    for geom in list(s.geoms):
        s.delete(geom)
    for mesh in list(s.meshes):
        s.delete(mesh)
    for act in list(s.actuators):
        s.delete(act)
    for eq in list(s.equalities):
        s.delete(eq)
    for ex in list(s.excludes):
        s.delete(ex)
    for body in s.bodies:
        if body.name != "world" and not body.explicitinertial:  # its geoms gave its inertia
            body.explicitinertial = True
            body.mass = 1e-3
            body.inertia = [1e-6, 1e-6, 1e-6]
    return s.compile()


class ArmIK:
    """Differential IK of one site of a kinematic arm model.

    Args:
        model: The kinematic model (:func:`kinematic_model`); its qpos is the arm's joints.
        site: Name of the end-effector site in ``model``.
        posture: (nq,) home posture for the posture task.
        dt: Integration step of one iteration, seconds (the control step).
        position_cost: FrameTask position cost.
        orientation_cost: FrameTask orientation cost (0: position only); a scalar or (3,) per
            axis of the site frame.
        posture_cost: PostureTask cost (scalar or (nv,)).
        max_velocity: Joint speed limit, rad/s (scalar for every joint, or name -> limit).
        iterations: QP iterations per :meth:`solve`.
        damping: Levenberg-Marquardt damping of the QP.
    """

    def __init__(
        self,
        model: Any,
        site: str,
        posture: ArrayLike,
        *,
        dt: float,
        position_cost: float = 1.0,
        orientation_cost: float | ArrayLike = 0.0,
        posture_cost: float | ArrayLike = 1e-2,
        max_velocity: float | Mapping[str, float] = 3.0,
        iterations: int = 2,
        damping: float = 1e-3,
    ) -> None:
        self.model = model
        self.site = site
        self.dt = float(dt)
        self.iterations = int(iterations)
        self.damping = float(damping)
        self.posture = np.asarray(posture, dtype=float).copy()  # (nq,)
        self.configuration = mink.Configuration(model, self.posture)
        self.frame = mink.FrameTask(
            frame_name=site,
            frame_type="site",
            position_cost=position_cost,
            orientation_cost=orientation_cost,
            lm_damping=1.0,
        )
        self.posture_task = mink.PostureTask(model, cost=posture_cost)
        self.posture_task.set_target(self.posture)
        names = [model.joint(j).name for j in range(model.njnt)]
        if isinstance(max_velocity, Mapping):
            vmax = {n: float(max_velocity[n]) for n in names if n in max_velocity}
        else:
            vmax = dict.fromkeys(names, float(max_velocity))
        self._config_limit = mink.ConfigurationLimit(model)
        self._velocity_limit = mink.VelocityLimit(model, vmax)
        self.limits: list[mink.Limit] = [self._config_limit, self._velocity_limit]
        self.tasks = [self.frame, self.posture_task]
        self._site_id = int(model.site(site).id)
        self._kinematics_fresh = False  # configuration.data holds the kinematics of its qpos
        self._lower: np.ndarray | None = None  # daqp's lower bounds and senses, by size
        self._sense: np.ndarray | None = None
        self._W = np.empty((6 + model.nv, model.nv))  # stacked weighted Jacobians
        self._eye = np.eye(model.nv)
        self._qvel = np.empty(model.nv)
        self._G = self._lean_limits()  # None: mink.build_ik's QP

    def site_pose(self, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: (3,) position and (3, 3) rotation of the site at ``q``."""
        self.configuration.update(np.asarray(q, dtype=float))
        self._kinematics_fresh = True
        d = self.configuration.data
        sid = self._site_id
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def solve(
        self,
        q: ArrayLike,
        pos: ArrayLike,
        rot: np.ndarray | None = None,
        iterations: int | None = None,
    ) -> np.ndarray:
        """(nq,) joints moving ``q`` towards the site pose (``pos`` (3,), ``rot`` (3, 3)).

        ``rot`` None keeps the site's current orientation as the target (position-only arms
        should pass ``orientation_cost=0``).
        """
        cfg = self.configuration
        q = np.asarray(q, dtype=float)
        if not (self._kinematics_fresh and np.array_equal(cfg.data.qpos, q)):
            cfg.update(q)  # else: the data already holds the kinematics of exactly q
        if rot is None:
            rot = cfg.data.site_xmat[self._site_id].reshape(3, 3)
        target = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(np.asarray(rot, dtype=float)), np.asarray(pos, dtype=float)
        )
        self.frame.set_target(target)
        n = self.iterations if iterations is None else int(iterations)
        for k in range(n):
            vel = self._velocity()
            # Configuration.integrate_inplace is mj_integratePos + update(): the last update
            # is left to the next solve, which needs it only if its q is another (site_pose,
            # a restart): one forward-kinematics pass fewer per control step
            mujoco.mj_integratePos(self.model, cfg.data.qpos, vel, self.dt)
            if k + 1 < n:
                cfg.update()
        self._kinematics_fresh = n == 0
        return cfg.q.copy()

    def _velocity(self) -> np.ndarray:
        """(nv,) joint velocity of one IK iteration: ``mink.solve_ik``'s QP without its glue.

        The QP is mink's (the frame and posture tasks' weighted residuals stacked into ``W``,
        ``H = W^T W`` plus the damping on the diagonal, ``c = -e^T W``; the limits' ``G dq <=
        h``), assembled with the same floating-point operations in the same order, and goes
        to daqp exactly as qpsolvers' daqp interface passes it (only inequalities: lower bounds
        -1e30, sense 0), so the solution is bit-identical to ``mink.solve_ik(..., "daqp")``
        (tests/test_render_ik_fast_paths.py). What is skipped is per-call Python: the limits
        check that only logs (``safety_break=False``), the generic task and limit loops, the
        constant parts rebuilt each call (the limits' ``G``, the posture Jacobian), qpsolvers'
        dispatch, problem checks and Solution object. An arm with other joints than hinges and
        slides (no such arm here) takes :func:`mink.build_ik`'s QP.
        """
        cfg = self.configuration
        if self._G is None:
            problem = mink.build_ik(cfg, self.tasks, self.dt, self.damping, self.limits)
            H, c, G = problem.P, problem.q, problem.G
            h = problem.h
            if G is None or h is None:  # no active limit: qpsolvers passes an empty block
                G, h = np.zeros((0, c.size)), np.zeros(0)
        else:
            H, c = self._objective()
            G, h = self._G, self._limits_h(cfg.q)
        m = h.size
        if self._lower is None or self._lower.size != m:
            self._lower = np.full(m, -1e30)
            self._sense = np.zeros(m, dtype=ctypes.c_int)
        x, _obj, exitflag, _info = daqp.solve(
            H, c, G, h, self._lower, self._sense, primal_start=None
        )
        if exitflag <= 0:
            raise mink.NoSolutionFound(SOLVER)
        vel: np.ndarray = x / self.dt
        return vel

    def _objective(self) -> tuple[np.ndarray, np.ndarray]:
        """mink's ``_compute_qp_objective`` for [frame task, posture task]: (nv, nv) H, (nv,) c."""
        cfg, pt, nv = self.configuration, self.posture_task, self.model.nv
        wj_f, we_f, mu_f = self.frame.compute_qp_residual(cfg)
        err = self._qvel  # PostureTask.compute_error: q minus the target, tangent space
        mujoco.mj_differentiatePos(self.model, err, 1.0, pt.target_q, cfg.q)
        we_p = pt.cost * (-pt.gain * err)
        mu_p = pt.lm_damping * float(we_p @ we_p)
        W = self._W
        W[:6] = wj_f
        W[6:] = pt.cost[:, None] * self._eye  # the posture Jacobian is the identity
        H = W.T @ W
        c = -(np.concatenate([we_f, we_p]) @ W)
        mu_total = 0.0
        mu_total += mu_f
        mu_total += mu_p
        H.flat[:: nv + 1] += self.damping + mu_total
        return H, c

    def _limits_h(self, q: np.ndarray) -> np.ndarray:
        """The limits' ``h`` at ``q``: ConfigurationLimit (gain * (upper - q), gain * (q -
        lower) on its joints) then VelocityLimit (dt * vmax twice), as mink stacks them."""
        cl, vl = self._config_limit, self._velocity_limit
        idx = cl.indices
        vmax = self.dt * vl.limit
        return np.concatenate(
            [cl.gain * (cl.upper - q)[idx], cl.gain * (q - cl.lower)[idx], vmax, vmax]
        )

    def _lean_limits(self) -> np.ndarray | None:
        """The limits' constant ``G`` if the fast path applies (hinge and slide joints, the
        two limits of ``__init__`` both active, no free joint in the posture task), else None."""
        m = self.model
        simple = all(int(t) in (2, 3) for t in m.jnt_type) and m.nq == m.nv  # slide, hinge
        cl, vl = self._config_limit, self._velocity_limit
        if not simple or cl.projection_matrix is None or vl.projection_matrix is None:
            return None
        if self.posture_task._v_ids is not None or len(cl._ball_qposadr):
            return None
        P, Pv = cl.projection_matrix, vl.projection_matrix
        return np.vstack([P, -P, Pv, -Pv])

    def converge(
        self,
        q: ArrayLike,
        pos: ArrayLike,
        rot: np.ndarray | None = None,
        *,
        tol: float = 1e-4,
        max_iterations: int = 400,
    ) -> np.ndarray:
        """Iterate :meth:`solve` until the site is within ``tol`` metres of ``pos`` (homing)."""
        qk = np.asarray(q, dtype=float)
        for _ in range(max_iterations // 4):
            qk = self.solve(qk, pos, rot, iterations=4)
            if np.linalg.norm(self.site_pose(qk)[0] - np.asarray(pos, float)) < tol:
                break
        return qk


def yaw_down_rotation(yaw: float) -> np.ndarray:
    """(3, 3) rotation of a tool frame whose z axis points up (tool pointing down along -z)
    and whose x axis has ``yaw`` about world z: the orientation target of a top-down grasp."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


__all__ = ["ArmIK", "kinematic_model", "yaw_down_rotation"]
