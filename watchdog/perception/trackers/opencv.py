"""Classical, weight-free multi-object tracker seeded from the initial boxes (OpenCV + NumPy).

Two methods:

* ``"color"`` (default): a colour-model segmentation tracker in the spirit of DAT (Possegger et
  al., "In defense of color-based model-free tracking", CVPR 2015). At frame 0 each entity gets a
  colour histogram of the pixels in its box that are unlike its surround; the background model
  is every pixel outside the entities. Per frame, each entity searches a window around its
  motion-predicted position; pixels whose colour is more likely the entity than the background
  are candidates, each pixel goes to the entity with the highest likelihood among those whose
  window covers it (so neighbours do not steal each other's pixels), and the connected
  components that overlap the predicted box form the entity's mask. The tracked box is the
  mask's bounding box.
* ``"mil"``: OpenCV's ``TrackerMIL`` per entity (box tracker).

``centroid="box"`` reports the tracked box's centre (what a plain box tracker gives);
``centroid="mask"`` (default) reports the centroid of the colour-segmented support inside the
tracked box, which estimates the same quantity as the simulator's mask centroids (for ``"mil"``
the support is the colour-model pixels inside the MIL box).

A mask with fewer than ``max(min_pixels, min_fraction * reference_pixels)`` pixels is degenerate:
the entity is invalid at that frame and the shared causal fill rule fills it
(:func:`~watchdog.perception.tracks.finalize`). While lost, the search window grows each frame
until the entity is found again.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.perception.tracks import Tracks, check_boxes, check_frames, finalize

METHODS = ("color", "mil")
CENTROIDS = ("mask", "box")


def _cv2() -> Any:
    try:
        import cv2
    except ImportError as exc:
        raise NotAvailableError(
            f"opencv tracker needs opencv-python-headless ({exc}); install the 'sim' or "
            "'perception' extra"
        ) from None
    return cv2


@dataclasses.dataclass
class _State:
    centre: np.ndarray  # (2,) last valid mask centroid
    size: np.ndarray  # (2,) w, h of the mask's box
    velocity: np.ndarray  # (2,) px / frame
    ref_pixels: float
    lost: int = 0


class OpenCVTracker:
    """Weight-free tracker (see module docstring).

    Args:
        method: ``"color"`` or ``"mil"``.
        centroid: ``"mask"`` (colour-support centroid) or ``"box"`` (box centre).
        bins: Colour histogram bins per RGB channel (a power of two, 4..64).
        min_pixels: Smallest mask that counts as seen.
        min_fraction: Smallest mask relative to the entity's reference size that counts as seen.
        search: Search window = ``search`` x the entity's box around its motion-predicted
            centre, plus the predicted motion and ``margin`` pixels.
        margin: Extra search margin in pixels (covers the motion prediction error).
        grow: Pixels the search window grows by per frame while the entity is lost.
        smoothing: Gaussian sigma (in bins) applied to the colour histograms.
        threshold: Likelihood ratio d_entity / (d_entity + d_background) a pixel must exceed.
        bg_threshold: Sum of absolute RGB differences from the learned background image above
            which a pixel counts as foreground (the camera is assumed static).
        extend: Add to each mask the connected foreground pixels no colour model claims (parts
            of an entity hidden at frame 0, e.g. a knife blade under the gripper).
    """

    name = "opencv"

    def __init__(
        self,
        method: str = "color",
        centroid: str = "mask",
        *,
        bins: int = 16,
        min_pixels: int = 4,
        min_fraction: float = 0.1,
        search: float = 1.3,
        margin: int = 4,
        grow: int = 4,
        smoothing: float = 0.7,
        threshold: float = 0.5,
        bg_threshold: int = 30,
        extend: bool = True,
    ) -> None:
        if method not in METHODS:
            raise ConfigError(f"opencv tracker: method must be one of {METHODS}, got {method!r}")
        if centroid not in CENTROIDS:
            raise ConfigError(
                f"opencv tracker: centroid must be one of {CENTROIDS}, got {centroid!r}"
            )
        if bins not in (4, 8, 16, 32, 64):
            raise ConfigError(f"opencv tracker: bins must be a power of two in 4..64, got {bins}")
        if not 0 <= min_fraction < 1 or min_pixels < 1 or search < 1 or margin < 0 or grow < 0:
            raise ConfigError(
                "opencv tracker: need 0 <= min_fraction < 1, min_pixels >= 1, search >= 1, "
                "margin >= 0, grow >= 0"
            )
        if not 0 < threshold < 1:
            raise ConfigError(f"opencv tracker: threshold must be in (0, 1), got {threshold}")
        _cv2()
        self.method = method
        self.centroid = centroid
        self.bins = int(bins)
        self.min_pixels = int(min_pixels)
        self.min_fraction = float(min_fraction)
        self.search = float(search)
        self.margin = int(margin)
        self.grow = int(grow)
        self.smoothing = float(smoothing)
        self.threshold = float(threshold)
        self.bg_threshold = int(bg_threshold)
        self.extend = bool(extend)
        self._shift = 8 - int(np.log2(self.bins))

    # ------------------------------------------------------------------ colour model
    def quantise(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) int32 colour bin of each pixel of an (H, W, 3) uint8 frame."""
        q = (frame >> self._shift).astype(np.int32)
        B = self.bins
        return (q[..., 0] * B + q[..., 1]) * B + q[..., 2]

    def _density(self, q: np.ndarray) -> np.ndarray:
        """Smoothed, normalised colour density (bins**3,) of the bin indices ``q``."""
        from scipy.ndimage import gaussian_filter

        B = self.bins
        h = np.bincount(q.ravel(), minlength=B**3).astype(np.float64).reshape(B, B, B)
        if self.smoothing > 0:
            h = gaussian_filter(h, self.smoothing, mode="constant")
        s = h.sum()
        return (h / s).ravel() if s > 0 else h.ravel()

    def _models(
        self, frame: np.ndarray, boxes: np.ndarray, present: np.ndarray
    ) -> tuple[
        list[np.ndarray | None], list[np.ndarray | None], list[np.ndarray | None], np.ndarray
    ]:
        """Per-entity likelihood LUTs and ownership weights (bins**3,), frame-0 supports (H, W),
        and the object LUT.

        An entity's likelihood LUT is d_c / (d_c + d_background) (densities, equal priors); its
        ownership weight is d_c where the LUT passes the threshold (0 elsewhere). Where two
        entities' search windows overlap, a pixel goes to the larger d_c times the entity's
        spatial prior (its pixel count over its window's area).

        The object LUT is d_objects / (d_objects + d_background) with a small floor, so colours
        seen in neither model count as object-like (0.5).
        """
        H, W = frame.shape[:2]
        q = self.quantise(frame)
        C = boxes.shape[0]
        ib = _int_boxes(boxes, H, W)
        in_any = np.zeros((H, W), bool)
        for c in np.flatnonzero(present).tolist():
            x0, y0, x1, y1 = ib[c]
            in_any[y0:y1, x0:x1] = True
        outside = q[~in_any]
        d_out = self._density(outside if outside.size else q)
        supports: list[np.ndarray | None] = [None] * C
        for c in np.flatnonzero(present).tolist():
            x0, y0, x1, y1 = ib[c]
            w, h = x1 - x0, y1 - y0
            m = max(8, int(0.5 * max(w, h)))
            X0, Y0, X1, Y1 = max(0, x0 - m), max(0, y0 - m), min(W, x1 + m), min(H, y1 + m)
            sup = np.zeros((H, W), bool)
            cut = _grabcut(frame, (x0, y0, x1, y1), (X0, Y0, X1, Y1))
            if cut is not None and cut.sum() >= self.min_pixels:
                sup[Y0:Y1, X0:X1] = cut
            else:  # fall back to the DAT object-vs-surround colour ratio
                ring = np.ones((Y1 - Y0, X1 - X0), bool)
                ring[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0] = False
                inside = q[y0:y1, x0:x1]
                surround = q[Y0:Y1, X0:X1][ring]
                d_in = self._density(inside)
                d_ring = self._density(surround) if surround.size else d_out
                lut0 = d_in / (d_in + d_ring + d_out + 1e-12)
                sup[y0:y1, x0:x1] = lut0[inside] > 1.0 / 3.0
            if sup.sum() < self.min_pixels:  # colours do not separate: take the whole box
                sup[y0:y1, x0:x1] = True
            supports[c] = sup
        union = np.zeros((H, W), bool)
        for s in supports:
            if s is not None:
                union |= s
        d_bg = self._density(q[~union] if (~union).any() else q)
        luts: list[np.ndarray | None] = [None] * C
        weights: list[np.ndarray | None] = [None] * C
        for c in np.flatnonzero(present).tolist():
            sup_c = supports[c]
            assert sup_c is not None
            d_c = self._density(q[sup_c])
            lut = d_c / (d_c + d_bg + 1e-12)
            luts[c] = lut.astype(np.float32)
            weights[c] = np.where(lut > self.threshold, d_c, 0.0).astype(np.float32)
        d_obj = self._density(q[union]) if union.any() else np.zeros_like(d_bg)
        eps = 1e-7
        lut_obj = ((d_obj + eps) / (d_obj + d_bg + 2 * eps)).astype(np.float32)
        return luts, weights, supports, lut_obj

    # ------------------------------------------------------------------ tracking
    def track(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray | None = None
    ) -> Tracks:
        frames = check_frames(frames)
        T, H, W = frames.shape[:3]
        b, p = check_boxes(boxes, (H, W), present)
        t0 = time.perf_counter()
        if self.method == "mil":
            raw, valid, out_boxes = self._track_mil(frames, b, p)
        else:
            raw, valid, out_boxes = self._track_color(frames, b, p)
        spf = (time.perf_counter() - t0) / T
        return finalize(
            raw,
            valid,
            backend=self.name,
            seconds_per_frame=spf,
            boxes=out_boxes,
            info={"method": self.method, "centroid": self.centroid},
        )

    def _measure(self, mask: np.ndarray, x0: int, y0: int) -> tuple[np.ndarray, np.ndarray]:
        ys, xs = np.nonzero(mask)
        box = np.array([xs.min() + x0, ys.min() + y0, xs.max() + 1 + x0, ys.max() + 1 + y0], float)
        if self.centroid == "mask":
            cen = np.array([xs.mean() + x0 + 0.0, ys.mean() + y0 + 0.0])
        else:
            cen = np.array([(box[0] + box[2] - 1) / 2, (box[1] + box[3] - 1) / 2])
        return cen, box

    def _track_color(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cv2 = _cv2()
        T, H, W = frames.shape[:3]
        C = boxes.shape[0]
        _, weights, supports, lut_obj = self._models(frames[0], boxes, present)
        raw = np.full((T, C, 2), np.nan)
        valid = np.zeros((T, C), bool)
        out_boxes = np.full((T, C, 4), np.nan)
        states: list[_State | None] = [None] * C
        union = np.zeros((H, W), bool)
        for c in np.flatnonzero(present).tolist():
            sup = supports[c]
            assert sup is not None
            union |= sup
            cen, box = self._measure(sup, 0, 0)
            raw[0, c], out_boxes[0, c], valid[0, c] = cen, box, True
            states[c] = _State(
                centre=_mask_centre(sup, 0, 0),
                size=np.array([box[2] - box[0], box[3] - box[1]], float),
                velocity=np.zeros(2),
                ref_pixels=float(sup.sum()),
            )
        # Background image: known where frame 0 shows no entity; learned elsewhere once revealed.
        kernel = np.ones((7, 7), np.uint8)
        known = cv2.dilate(union.astype(np.uint8), kernel) == 0
        bg = frames[0].astype(np.float32)
        prev = frames[0].astype(np.int16)
        best = np.zeros((H, W), np.float32)
        owner = np.full((H, W), -1, np.int32)
        cover = np.zeros((H, W), bool)
        for t in range(1, T):
            frame = frames[t]
            cur = frame.astype(np.int16)
            q = self.quantise(frame)
            diff = np.abs(cur - bg).sum(-1)
            evidence = np.where(known, diff > self.bg_threshold, lut_obj[q] >= 0.5)
            best.fill(0.0)
            owner.fill(-1)
            cover.fill(False)
            windows: dict[int, tuple[int, int, int, int]] = {}
            for c in np.flatnonzero(present).tolist():
                st = states[c]
                wgt = weights[c]
                assert st is not None and wgt is not None
                x0, y0, x1, y1 = self._window(st, W, H)
                if x1 - x0 < 2 or y1 - y0 < 2:
                    st.lost += 1
                    continue
                windows[c] = (x0, y0, x1, y1)
                cover[y0:y1, x0:x1] = True
                prior = st.ref_pixels / float((x1 - x0) * (y1 - y0))
                sc = wgt[q[y0:y1, x0:x1]] * evidence[y0:y1, x0:x1] * np.float32(prior)
                bw = best[y0:y1, x0:x1]
                upd = sc > bw
                bw[upd] = sc[upd]
                owner[y0:y1, x0:x1][upd] = c
            for c, (x0, y0, x1, y1) in windows.items():
                st = states[c]
                assert st is not None
                claimed = best[y0:y1, x0:x1] > 0
                fg = (owner[y0:y1, x0:x1] == c) & claimed
                mask = self._select(cv2, fg, st, x0, y0)
                n = 0 if mask is None else int(mask.sum())
                if mask is None or n < max(self.min_pixels, self.min_fraction * st.ref_pixels):
                    st.lost += 1
                    st.velocity *= 0.5
                    continue
                if self.extend:
                    mask = _extend(cv2, mask, evidence[y0:y1, x0:x1] & ~claimed)
                n = int(mask.sum())
                if n < max(self.min_pixels, self.min_fraction * st.ref_pixels):
                    st.lost += 1
                    st.velocity *= 0.5
                    continue
                cen, box = self._measure(mask, x0, y0)
                centre = _mask_centre(mask, x0, y0)
                raw[t, c], out_boxes[t, c], valid[t, c] = cen, box, True
                if st.lost == 0:
                    st.velocity = 0.5 * st.velocity + 0.5 * (centre - st.centre)
                else:
                    st.velocity = np.zeros(2)
                st.centre = centre
                if n >= 0.5 * st.ref_pixels:
                    st.size = 0.8 * st.size + 0.2 * np.array([box[2] - box[0], box[3] - box[1]])
                    st.ref_pixels = 0.95 * st.ref_pixels + 0.05 * n
                st.lost = 0
            # learn the background away from every entity's search window
            free = ~cover & (np.abs(cur - prev).sum(-1) <= self.bg_threshold // 2)
            bg[free & known] += 0.1 * (cur[free & known] - bg[free & known])
            new = free & ~known
            bg[new] = cur[new]
            known |= new
            prev = cur
        return raw, valid, out_boxes

    def _window(self, st: _State, W: int, H: int) -> tuple[int, int, int, int]:
        """Pixel range [x0, x1) x [y0, y1) where the entity may lie this frame: its predicted
        box grown by ``search``, the motion and ``margin``, plus ``grow`` per frame lost."""
        pred = st.centre + st.velocity
        half = 0.5 * st.size * self.search + np.abs(st.velocity) + self.margin + self.grow * st.lost
        x0 = int(max(0, np.floor(pred[0] - half[0])))
        y0 = int(max(0, np.floor(pred[1] - half[1])))
        x1 = int(min(W, np.ceil(pred[0] + half[0]) + 1))
        y1 = int(min(H, np.ceil(pred[1] + half[1]) + 1))
        return x0, y0, x1, y1

    def _select(self, cv2: Any, fg: np.ndarray, st: _State, x0: int, y0: int) -> np.ndarray | None:
        """The connected components of ``fg`` that belong to the entity (None: none)."""
        if not fg.any():
            return None
        n, labels, stats, cents = cv2.connectedComponentsWithStats(
            fg.astype(np.uint8), connectivity=8
        )
        if n <= 1:
            return None
        pred = st.centre + st.velocity - np.array([x0, y0])
        hw = 0.5 * st.size + 2.0
        # components overlapping the predicted box
        left, top = stats[1:, 0], stats[1:, 1]
        right, bottom = left + stats[1:, 2], top + stats[1:, 3]
        overlap = (
            (left <= pred[0] + hw[0])
            & (right >= pred[0] - hw[0])
            & (top <= pred[1] + hw[1])
            & (bottom >= pred[1] - hw[1])
        )
        keep = np.flatnonzero(overlap) + 1
        if st.lost > 0 or keep.size == 0:
            # re-acquire: the component nearest the last position among those of plausible size
            area = stats[1:, 4].astype(float)
            ok = area >= max(self.min_pixels, 0.3 * st.ref_pixels)
            if not ok.any():
                return None
            d = np.linalg.norm(cents[1:] - pred[None], axis=1)
            d[~ok] = np.inf
            keep = np.array([int(np.argmin(d)) + 1])
        mask = np.isin(labels, keep)
        return mask

    def _track_mil(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cv2 = _cv2()
        T, H, W = frames.shape[:3]
        C = boxes.shape[0]
        luts = self._models(frames[0], boxes, present)[0] if self.centroid == "mask" else None
        raw = np.full((T, C, 2), np.nan)
        valid = np.zeros((T, C), bool)
        out_boxes = np.full((T, C, 4), np.nan)
        trackers: dict[int, Any] = {}
        bgr0 = np.ascontiguousarray(frames[0][..., ::-1])
        for c in np.flatnonzero(present).tolist():
            x0, y0, x1, y1 = _int_boxes(boxes[c : c + 1], H, W)[0]
            tr = cv2.TrackerMIL_create()
            tr.init(bgr0, (int(x0), int(y0), int(max(1, x1 - x0)), int(max(1, y1 - y0))))
            trackers[int(c)] = tr
        for t in range(T):
            bgr = np.ascontiguousarray(frames[t][..., ::-1])
            q = self.quantise(frames[t]) if luts is not None else None
            for c, tr in trackers.items():
                if t == 0:
                    ok, (bx, by, bw, bh) = True, _xywh(boxes[c])
                else:
                    ok, (bx, by, bw, bh) = tr.update(bgr)
                if not ok:
                    continue
                box = np.array([bx, by, bx + bw, by + bh], float)
                cen = np.array([bx + (bw - 1) / 2, by + (bh - 1) / 2])
                if q is not None and luts is not None:
                    lut = luts[c]
                    assert lut is not None
                    x0, y0, x1, y1 = _int_boxes(box[None], H, W)[0]
                    fg = lut[q[y0:y1, x0:x1]] > self.threshold
                    if fg.sum() < self.min_pixels:
                        continue
                    cen = _mask_centre(fg, x0, y0)
                raw[t, c], out_boxes[t, c], valid[t, c] = cen, box, True
        return raw, valid, out_boxes


def _grabcut(
    frame: np.ndarray, box: tuple[int, int, int, int], crop: tuple[int, int, int, int]
) -> np.ndarray | None:
    """GrabCut foreground of ``box`` inside the ``crop`` region ((Y1-Y0, X1-X0) bool), or None.

    Outside the box is background, inside is probable foreground (``GC_INIT_WITH_RECT``).
    """
    cv2 = _cv2()
    x0, y0, x1, y1 = box
    X0, Y0, X1, Y1 = crop
    if x1 - x0 < 2 or y1 - y0 < 2 or (X0, Y0, X1, Y1) == (x0, y0, x1, y1):
        return None
    img = np.ascontiguousarray(frame[Y0:Y1, X0:X1, ::-1])
    mask = np.zeros(img.shape[:2], np.uint8)
    rect = (x0 - X0, y0 - Y0, x1 - x0, y1 - y0)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    try:
        cv2.grabCut(img, mask, rect, bgd, fgd, 5, cv2.GC_INIT_WITH_RECT)
    except cv2.error:
        return None
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


def _extend(cv2: Any, mask: np.ndarray, unexplained: np.ndarray) -> np.ndarray:
    """``mask`` plus the pixels of ``unexplained`` connected to it (at most 3x its size)."""
    both = (mask | unexplained).astype(np.uint8)
    n, labels = cv2.connectedComponents(both, connectivity=8)
    if n <= 1:
        return mask
    keep = np.unique(labels[mask])
    keep = keep[keep > 0]
    grown = np.isin(labels, keep)
    return grown if grown.sum() <= 3 * mask.sum() else mask


def _xywh(box: np.ndarray) -> tuple[float, float, float, float]:
    return float(box[0]), float(box[1]), float(box[2] - box[0]), float(box[3] - box[1])


def _int_boxes(boxes: np.ndarray, H: int, W: int) -> np.ndarray:
    """(C, 4) integer pixel ranges [x0, x1) x [y0, y1), at least one pixel, inside the image."""
    b = np.nan_to_num(np.asarray(boxes, float))
    x0 = np.clip(np.floor(b[:, 0]), 0, W - 1)
    y0 = np.clip(np.floor(b[:, 1]), 0, H - 1)
    x1 = np.clip(np.ceil(b[:, 2]), x0 + 1, W)
    y1 = np.clip(np.ceil(b[:, 3]), y0 + 1, H)
    return np.stack([x0, y0, x1, y1], 1).astype(np.int64)


def _mask_centre(mask: np.ndarray, x0: int, y0: int) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean() + x0, ys.mean() + y0])
