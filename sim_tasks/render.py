"""Offscreen RGB + segmentation rendering, with per-entity mask centroids.

One GL context per process, created on first use and shared by every scene (creating a context
costs 0.1-0.3 s). Each model gets its own ``MjrContext`` (it holds the model's meshes and
textures); scenes keep theirs, so generating many episodes from one scene never recreates it.

Per frame the scene is updated once and drawn twice: RGB, then segmentation (flat id colours).
Segmentation pixels are decoded straight to entity indices through a geom -> entity table, and
only the entities' pixels are reduced (``bincount``), so no (H, W, 2) id image is ever built and
no per-pixel pass runs beyond a few uint8 range tests (issue 21: the rollout's own cost per frame
is what keeps generation below the raw physics-plus-render limit).
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from ._gl import create_context, mujoco

_GL: Any = None


# (renderer, thread) whose offscreen buffer is bound in the current GL context: a renderer that
# draws again in the same thread, with no other renderer or context switch in between, skips
# make_current + mjr_setBuffer (about 0.1 ms a frame with EGL, twice per frame)
_BOUND: tuple[int, int] | None = None


def _gl_context() -> Any:
    global _GL, _BOUND
    if _GL is None:
        _GL = create_context(640, 480)
    _GL.make_current()
    _BOUND = None  # whoever called this may bind another buffer
    return _GL


class FrameRenderer:
    """Renders one model's camera to RGB and entity masks.

    Args:
        model: Compiled model.
        camera: Camera name.
        height, width: Image size in pixels (at most the model's offscreen buffer).
        geom_entity: (ngeom,) entity index per geom, -1 for geoms of no entity.
        n_entities: C.
        shadows: Render shadows (off by default: ~5x slower at 256²).
    """

    def __init__(
        self,
        model: Any,
        camera: str,
        height: int,
        width: int,
        geom_entity: np.ndarray,
        n_entities: int,
        *,
        shadows: bool = False,
    ) -> None:
        self.model = model
        self.height, self.width = int(height), int(width)
        self.shadows = bool(shadows)
        _gl_context()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=max(200, 4 * model.ngeom))
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = model.camera(camera).id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._geom_entity = np.asarray(geom_entity, dtype=np.int32)
        self._geom_entity_list: list[int] = self._geom_entity.tolist()
        self.C = int(n_entities)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._seg = np.empty((self.height, self.width, 3), dtype=np.uint8)
        # buffers of entity_centroids, reused frame to frame
        self._mask = np.empty((self.height, self.width), dtype=bool)
        self._hit = np.empty((self.height, self.width), dtype=bool)
        self._tmp8 = np.empty((self.height, self.width), dtype=np.uint8)
        self._red = np.empty((self.height, self.width), dtype=np.uint8)
        self._geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)

    def close(self) -> None:
        if self._ctx is not None:
            _gl_context()
            self._ctx.free()
            self._ctx = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def update(self, data: Any) -> None:
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._opt,
            self._pert,
            self._cam,
            mujoco.mjtCatBit.mjCAT_ALL.value,
            self._scene,
        )

    def _bind(self) -> None:
        """Make the GL context current and draw into this model's offscreen buffer: another
        model's ``MjrContext`` may have bound its own since (the first frame after a switch
        between scene variations came out black)."""
        global _BOUND
        me = (id(self), threading.get_ident())
        if _BOUND == me:
            return
        _gl_context()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        _BOUND = me

    def render_rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 of the last ``update``; a view valid until the next call."""
        self._bind()
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        return self._rgb[::-1]

    def _seg_pass(self) -> int:
        """Draw the segmentation pass into ``self._seg``; returns the scene's geom count."""
        self._bind()
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        mujoco.mjr_readPixels(self._seg, None, self._rect, self._ctx)
        return int(self._scene.ngeom)

    def _segid_to_entity(self, n: int) -> np.ndarray:
        """(n + 2,) entity index per id colour (segid + 1; 0 = background), -1 for none."""
        # Python ints and a list, then one array: numpy item access per geom costs twice as much
        lut = [-1] * (n + 2)
        geom_type, geom_entity = self._geom_type, self._geom_entity_list
        for g in self._scene.geoms[:n]:
            if g.objtype == geom_type:
                segid = g.segid
                if segid >= 0:
                    lut[segid + 1] = geom_entity[g.objid]
        return np.array(lut, dtype=np.int64)

    def _segids(self, n: int) -> np.ndarray:
        """(H * W,) id colour per pixel in read-back (bottom-up) order."""
        if n < 255:  # ids fit in the red channel (the usual case: a few dozen geoms)
            return self._seg[:, :, 0].ravel()
        seg = self._seg.reshape(-1, 3).astype(np.int64)
        return np.minimum(seg[:, 0] | (seg[:, 1] << 8) | (seg[:, 2] << 16), n + 1)

    def render_entities(self) -> np.ndarray:
        """Segmentation of the last ``update``: (H, W) int64 entity index per pixel, -1 elsewhere."""
        n = self._seg_pass()
        return self._entity_image(n)

    def _entity_image(self, n: int) -> np.ndarray:
        lut = self._segid_to_entity(n)
        return lut[self._segids(n)].reshape(self.height, self.width)[::-1]

    def entity_centroids(
        self, *, with_image: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Segmentation render of the last update, reduced per entity.

        The entities' pixels are found first, and only they are reduced: a whole-image pass
        (a ``bincount`` or a table look-up over every pixel, 65 k at 256²) costs about 1 ms a
        frame, several times the rest. The entities' id colours form a few runs of consecutive
        ids (their geoms are consecutive in the scene), so a few uint8 range tests on the red
        channel (copied contiguous) make the mask, ``np.flatnonzero`` gives its pixels (a few
        percent of the image), and ``bincount`` over those gives counts and coordinate sums per entity.
        Coordinates are integers, so the float sums are exact in any order: the centroids are
        bit-identical to per-entity mask means.

        Returns:
            centroids: (C, 2) mask centroids (x = column, y = row); NaN where the mask is empty.
            counts: (C,) pixels per entity.
            entity_image: (H, W) entity index per pixel (-1 elsewhere) if ``with_image``.
        """
        n = self._seg_pass()
        lut = self._segid_to_entity(n)
        C, H = self.C, self.height
        if n < 255:  # ids in the red channel, copied contiguous (range tests run 10x faster)
            red = self._red
            np.copyto(red, self._seg[:, :, 0])
            flat = red.ravel()
            px = np.flatnonzero(self._entity_mask(red, lut))
        else:
            flat = self._segids(n)
            px = np.flatnonzero(lut[flat] >= 0)
        ent = lut[flat[px]]
        rows, cols = np.divmod(px, self.width)  # read-back order: rows bottom-up
        counts = np.bincount(ent, minlength=C)[:C]
        with np.errstate(invalid="ignore", divide="ignore"):
            cx = np.bincount(ent, weights=cols, minlength=C)[:C] / counts
            cy = np.bincount(ent, weights=(H - 1) - rows, minlength=C)[:C] / counts
        image = None
        if with_image:
            image = lut[self._segids(n)].reshape(self.height, self.width)[::-1]
        return np.stack([cx, cy], axis=-1), counts.astype(np.int64), image

    def _entity_mask(self, red: np.ndarray, lut: np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels whose id colour (``red``, uint8) belongs to an entity.

        One uint8 range test per run of consecutive entity ids (wrapping subtraction: ``red -
        a <= b - a`` is ``a <= red <= b``); a look-up table over every pixel when the runs are
        many. The buffers are reused frame to frame.
        """
        on = np.flatnonzero(lut >= 0)  # entity id colours, ascending
        mask, tmp, hit = self._mask, self._tmp8, self._hit
        if len(on) == 0:
            mask[:] = False
            return mask
        cut = np.flatnonzero(np.diff(on) != 1) + 1
        starts, ends = on[np.r_[0, cut]], on[np.r_[cut - 1, len(on) - 1]]
        if len(starts) > 8:  # scattered ids: one table look-up instead of many range tests
            np.take(lut >= 0, red, out=mask)
            return mask
        for k, (a, b) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
            np.subtract(red, np.uint8(a), out=tmp)
            np.less_equal(tmp, np.uint8(b - a), out=mask if k == 0 else hit)
            if k:
                np.logical_or(mask, hit, out=mask)
        return mask
