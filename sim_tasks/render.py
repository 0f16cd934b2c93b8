"""Offscreen RGB + segmentation rendering, with per-entity mask centroids.

One GL context per process, created on first use and shared by every scene (creating a context
costs 0.1-0.3 s). Each model gets its own ``MjrContext`` (it holds the model's meshes and
textures); scenes keep theirs, so generating many episodes from one scene never recreates it.

Per frame the scene is updated once and drawn twice: RGB, then segmentation (flat id colours).
Segmentation pixels are decoded straight to entity indices through a geom -> entity table and
reduced with ``bincount``, so no (H, W, 2) id image is ever built.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._gl import create_context, mujoco

_GL: Any = None


def _gl_context() -> Any:
    global _GL
    if _GL is None:
        _GL = create_context(640, 480)
    _GL.make_current()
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
        self.C = int(n_entities)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._seg = np.empty((self.height, self.width, 3), dtype=np.uint8)
        # Pixel index grids in the top-down image convention; readPixels returns rows bottom-up.
        rows = np.repeat(np.arange(self.height - 1, -1, -1, dtype=np.float64), self.width)
        cols = np.tile(np.arange(self.width, dtype=np.float64), self.height)
        self._rows, self._cols = rows, cols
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
        _gl_context()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)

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
        lut = np.full(n + 2, -1, dtype=np.int64)
        geom_type = self._geom_type
        for g in self._scene.geoms[:n]:
            if g.objtype == geom_type and g.segid >= 0:
                lut[g.segid + 1] = self._geom_entity[g.objid]
        return lut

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

        Per-id pixel counts and coordinate sums come from three ``bincount`` calls over the raw
        id image; they are then summed per entity through the (tiny) id -> entity table.

        Returns:
            centroids: (C, 2) mask centroids (x = column, y = row); NaN where the mask is empty.
            counts: (C,) pixels per entity.
            entity_image: (H, W) entity index per pixel (-1 elsewhere) if ``with_image``.
        """
        n = self._seg_pass()
        ids = self._segids(n)
        m = n + 2
        cnt = np.bincount(ids, minlength=m)[:m]
        sx = np.bincount(ids, weights=self._cols, minlength=m)[:m]
        sy = np.bincount(ids, weights=self._rows, minlength=m)[:m]
        lut = self._segid_to_entity(n)
        keep = lut >= 0
        ent = lut[keep]
        C = self.C
        counts = np.bincount(ent, weights=cnt[keep], minlength=C)[:C]
        with np.errstate(invalid="ignore", divide="ignore"):
            cx = np.bincount(ent, weights=sx[keep], minlength=C)[:C] / counts
            cy = np.bincount(ent, weights=sy[keep], minlength=C)[:C] / counts
        image = lut[ids].reshape(self.height, self.width)[::-1] if with_image else None
        return np.stack([cx, cy], axis=-1), counts.astype(np.int64), image
