"""The per-frame and per-step fast paths of issue 21 give the very numbers of the plain ones.

* ``FrameRenderer.entity_centroids`` reduces only the entities' pixels (uint8 range tests, or a
  look-up table when the ids are scattered, or 24-bit ids past 254 geoms): its counts and
  centroids must equal per-entity mask means of the id image, bit for bit, in every branch.
* ``ArmIK._velocity`` hands mink's QP to daqp without ``mink.solve_ik``'s glue, and ``solve``
  leaves the last forward-kinematics pass to the next call: both must give ``mink.solve_ik``'s
  joints bit for bit, also when ``site_pose`` (another configuration) runs in between.
"""

from __future__ import annotations

import copy

import mink
import numpy as np
import pytest

import sim_tasks
from sim_tasks import make_scene
from sim_tasks.embodiments import available_embodiments, get_embodiment
from sim_tasks.embodiments.ik import SOLVER, ArmIK, yaw_down_rotation
from sim_tasks.rollout import _renderer


def _naive(lut: np.ndarray, ids: np.ndarray, C: int, H: int, W: int):
    """(C, 2) centroids and (C,) counts from one boolean mask per entity (top-down image)."""
    ent = lut[ids].reshape(H, W)[::-1]  # read-back rows are bottom-up
    rows, cols = np.mgrid[0:H, 0:W]
    cent = np.full((C, 2), np.nan)
    counts = np.zeros(C, dtype=np.int64)
    for c in range(C):
        m = ent == c
        counts[c] = m.sum()
        if counts[c]:
            cent[c] = (cols[m].sum() / counts[c], rows[m].sum() / counts[c])
    return cent, counts, ent


@pytest.fixture(scope="module")
def renderer():
    scene = make_scene("table_setting")
    return _renderer(scene, 64, 48, False)


@pytest.mark.parametrize("layout", ["runs", "scattered", "none", "24bit"])
def test_entity_centroids_equal_per_entity_mask_means(renderer, monkeypatch, layout) -> None:
    r = renderer
    H, W, C = r.height, r.width, r.C
    rng = np.random.default_rng(["runs", "scattered", "none", "24bit"].index(layout))
    n = 300 if layout == "24bit" else 40
    lut = np.full(n + 2, -1, dtype=np.int64)  # id colour (segid + 1) -> entity
    if layout == "runs":  # two runs of consecutive ids, like objects then the gripper
        lut[5:12] = rng.integers(0, C, 7)
        lut[20:23] = C - 1
    elif layout == "scattered":  # every other id: more runs than range tests are worth
        lut[2:40:2] = rng.integers(0, C, 19)
    elif layout == "24bit":  # ids past the red channel
        lut[250:280] = rng.integers(0, C, 30)
    ids = rng.integers(0, n + 2, H * W)
    seg = np.zeros((H * W, 3), dtype=np.uint8)
    seg[:, 0], seg[:, 1], seg[:, 2] = ids & 255, (ids >> 8) & 255, ids >> 16

    def seg_pass() -> int:  # the segmentation read-back, with the synthetic ids
        r._seg[...] = seg.reshape(H, W, 3)
        return n

    monkeypatch.setattr(r, "_seg_pass", seg_pass)
    monkeypatch.setattr(r, "_segid_to_entity", lambda _n: lut)
    cent, counts, image = r.entity_centroids(with_image=True)
    want_cent, want_counts, want_image = _naive(lut, ids, C, H, W)
    assert counts.dtype == np.int64 and cent.dtype == np.float64
    np.testing.assert_array_equal(counts, want_counts)
    np.testing.assert_array_equal(cent, want_cent)  # bit for bit, NaN where empty
    np.testing.assert_array_equal(image, want_image)
    if layout == "none":
        assert (counts == 0).all() and np.isnan(cent).all()
    else:
        assert counts.sum() > 0


def test_rendered_centroids_equal_mask_means_of_the_entity_image() -> None:
    """On real frames (the gripper and, when installed, an arm that occludes the objects)."""
    cases = [("table_setting", "gripper")]
    cases += [("conveyor_sorting", "so101")] if "so101" in available_embodiments() else []
    for task, emb in cases:
        scene = make_scene(task, embodiment=emb)
        r = _renderer(scene, 96, 96, False)
        scene.reset(sim_tasks.scene_rng(1))
        for _ in range(3):
            for _ in range(20):
                scene.step()
            r.update(scene.data)
            r.render_rgb()
            cent, counts, ent = r.entity_centroids(with_image=True)
            assert ent is not None
            rows, cols = np.mgrid[0:96, 0:96]
            for c in range(r.C):
                m = ent == c
                assert counts[c] == m.sum() > 0, (task, emb, c)
                np.testing.assert_array_equal(
                    cent[c], (cols[m].sum() / counts[c], rows[m].sum() / counts[c])
                )


# ----------------------------------------------------------------------------- IK
def _arm_iks() -> list[tuple[str, ArmIK]]:
    out = []
    for emb in available_embodiments():
        if emb == "gripper":
            continue
        task = (get_embodiment(emb).tasks or ("table_setting",))[0]
        hand = make_scene(task, embodiment=emb).gripper
        iks = list(getattr(hand, "iks", ()) or [getattr(hand, "ik", None)])
        out += [(emb, ik) for ik in iks if isinstance(ik, ArmIK)]
    return out


ARM_IKS = _arm_iks()


def _mink_solve(ik: ArmIK, q, pos, rot, iterations: int) -> np.ndarray:
    """``ArmIK.solve`` as it was: ``mink.solve_ik`` and ``integrate_inplace`` every iteration."""
    cfg = ik.configuration
    cfg.update(np.asarray(q, dtype=float))
    ik.frame.set_target(
        mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot), np.asarray(pos))
    )
    for _ in range(iterations):
        vel = mink.solve_ik(cfg, ik.tasks, ik.dt, SOLVER, damping=ik.damping, limits=ik.limits)
        cfg.integrate_inplace(vel, ik.dt)
    ik._kinematics_fresh = False
    return cfg.q.copy()


@pytest.mark.skipif(not ARM_IKS, reason="no arm assets installed")
@pytest.mark.parametrize("k", range(len(ARM_IKS)), ids=[e for e, _ in ARM_IKS])
def test_lean_ik_is_mink_solve_ik_bit_for_bit(k) -> None:
    _emb, ik = ARM_IKS[k]
    ref = copy.deepcopy(ik)  # its own configuration: the reference never refreshes ik's
    rng = np.random.default_rng(k)
    lo, hi = ik.model.jnt_range[:, 0], ik.model.jnt_range[:, 1]
    q0 = np.clip(ik.posture + rng.normal(0, 0.2, ik.posture.size), lo, hi)
    home = ik.site_pose(q0)[0]
    q_new, q_old = q0.copy(), q0.copy()
    for step in range(40):
        pos = home + rng.normal(0, 0.05, 3)
        rot = yaw_down_rotation(float(rng.uniform(-1, 1)))
        its = 1 + step % 3
        q_old = _mink_solve(ref, q_old, pos, rot, its)
        q_new = ik.solve(q_new, pos, rot, its)
        np.testing.assert_array_equal(q_new, q_old)
        if step % 7 == 3:  # forward kinematics of another configuration in between
            ik.site_pose(q0)
    assert not np.array_equal(q_new, q0)  # the targets moved the arm
