"""The one immutable episode type that flows scene -> episode -> graph -> detector.

An :class:`Episode` holds the image-plane tracks of C entities (the end-effector included) over
T steps, their validity, and the step labels (paper §3.1, C.3). Construction validates every field
and raises :class:`~watchdog.core.errors.EpisodeError` naming the field and the episode.

Shapes::

    positions        (T, C, 2)  float64, pixels, (x = column, y = row)
    valid            (T, C)     bool
    labels           (T,)       int8, 1 from ``onset_step`` on
    entity_classes   (C,)       int64, coarse class index for the semantic embedding (B.2)
    world_positions  (T, C, 3)  float64, metres (optional, sim ground truth)
    actions          (T, A)     float64 (optional)
    proprio          (T, P)     float64 (optional)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import EpisodeError

NOMINAL = "nominal"

_OPTIONAL_ARRAYS = ("world_positions", "actions", "proprio")
ARRAY_FIELDS = ("positions", "valid", "labels", "entity_classes", *_OPTIONAL_ARRAYS)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    if a.flags.writeable and a.base is not None:
        a = a.copy()
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Episode:
    """One recorded or simulated episode.

    Attributes:
        task: Task name, e.g. ``"table_setting"``.
        entity_names: The C entity names, e.g. ``("plate", ..., "gripper")``.
        entity_classes: (C,) coarse class index per entity.
        positions: (T, C, 2) image-plane centroids in pixels.
        valid: (T, C) whether each entity was observed at each step. Invalid entries hold the
            causal fill of :func:`forward_fill` by convention (last valid centroid, zeros before
            the first), never NaN; detectors must not read them (check_detector scrambles
            them).
        labels: (T,) 0/1 step labels, 1 from ``onset_step`` on.
        image_size: (H, W) of the image the pixels refer to.
        fps: Recording rate.
        failure: ``"nominal"`` or the failure mode's name.
        benign: The benign variations applied (labels stay 0).
        onset_step: First failing step, or None for nominal and benign episodes.
        seed: Seed the episode was generated from, if any.
        episode_id: Identifier unique within a dataset.
        meta: JSON-serialisable metadata (injection record, perception source, ...).
        world_positions: Optional (T, C, 3) ground-truth positions in metres.
        actions: Optional (T, A) commands.
        proprio: Optional (T, P) proprioception.
        root: Directory that relative paths in ``meta`` (``meta["video"]``) refer to; set by
            the readers, not stored, and not part of the digest.
    """

    task: str
    entity_names: tuple[str, ...]
    entity_classes: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    labels: np.ndarray
    image_size: tuple[int, int]
    fps: float
    failure: str = NOMINAL
    benign: tuple[str, ...] = ()
    onset_step: int | None = None
    seed: int | None = None
    episode_id: str = ""
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    world_positions: np.ndarray | None = None
    actions: np.ndarray | None = None
    proprio: np.ndarray | None = None
    root: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "entity_names", tuple(str(n) for n in self.entity_names))
        set_(self, "benign", tuple(str(b) for b in self.benign))
        set_(self, "image_size", tuple(int(v) for v in self.image_size))
        set_(self, "fps", float(self.fps))
        if self.onset_step is not None:
            set_(self, "onset_step", int(self.onset_step))
        if self.seed is not None:
            set_(self, "seed", int(self.seed))
        self._validate()

    # ------------------------------------------------------------------ validation
    def _fail(self, field: str, problem: str) -> EpisodeError:
        name = self.episode_id or f"{self.task}/seed={self.seed}"
        return EpisodeError(f"episode {name!r}: field {field!r} {problem}")

    def _array(self, field: str, dtype: Any, ndim: int) -> np.ndarray:
        raw = getattr(self, field)
        try:
            arr = np.asarray(raw)
        except Exception as exc:
            raise self._fail(field, f"is not an array ({exc})") from None
        if arr.ndim != ndim:
            raise self._fail(field, f"must have {ndim} dimensions, got shape {arr.shape}")
        if dtype is bool:
            if arr.dtype != np.bool_:
                if not np.isin(arr, (0, 1)).all():
                    raise self._fail(field, "must be boolean")
                arr = arr.astype(bool)
        elif np.issubdtype(dtype, np.integer):
            if not (np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_):
                if arr.size and not np.all(np.mod(arr, 1) == 0):
                    raise self._fail(field, f"must hold integers, got dtype {arr.dtype}")
            arr = arr.astype(dtype)
        else:
            if not np.issubdtype(arr.dtype, np.number):
                raise self._fail(field, f"must be numeric, got dtype {arr.dtype}")
            arr = arr.astype(dtype)
        arr = _frozen(arr)
        object.__setattr__(self, field, arr)
        return arr

    def _validate(self) -> None:
        if not self.task:
            raise self._fail("task", "is empty")
        C = len(self.entity_names)
        if C == 0:
            raise self._fail("entity_names", "is empty")
        if len(set(self.entity_names)) != C:
            raise self._fail("entity_names", f"has duplicates: {list(self.entity_names)}")
        pos = self._array("positions", np.float64, 3)
        T = pos.shape[0]
        if pos.shape[1:] != (C, 2):
            raise self._fail("positions", f"must have shape (T, {C}, 2), got {pos.shape}")
        if T == 0:
            raise self._fail("positions", "has zero steps")
        valid = self._array("valid", bool, 2)
        if valid.shape != (T, C):
            raise self._fail("valid", f"must have shape ({T}, {C}), got {valid.shape}")
        if not np.isfinite(pos[valid]).all():
            bad = np.argwhere(~np.isfinite(pos).all(-1) & valid)[0]
            raise self._fail(
                "positions",
                f"has a non-finite coordinate at step {bad[0]} for entity "
                f"{self.entity_names[bad[1]]!r} marked valid",
            )
        if not np.isfinite(pos).all():
            raise self._fail(
                "positions", "has non-finite values at invalid steps; forward-fill them"
            )
        classes = self._array("entity_classes", np.int64, 1)
        if classes.shape != (C,):
            raise self._fail("entity_classes", f"must have shape ({C},), got {classes.shape}")
        if (classes < 0).any():
            raise self._fail("entity_classes", "must be non-negative")
        labels = self._array("labels", np.int8, 1)
        if labels.shape != (T,):
            raise self._fail("labels", f"must have shape ({T},), got {labels.shape}")
        if not np.isin(labels, (0, 1)).all():
            raise self._fail("labels", "must be 0/1")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise self._fail("image_size", f"must be (H, W) > 0, got {self.image_size}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise self._fail("fps", f"must be positive, got {self.fps}")
        if self.onset_step is None:
            if labels.any():
                raise self._fail("labels", "has failure steps but onset_step is None")
            if self.failure != NOMINAL:
                raise self._fail("onset_step", f"is None for failure {self.failure!r}")
        else:
            if not 0 <= self.onset_step < T:
                raise self._fail("onset_step", f"{self.onset_step} is outside [0, {T})")
            expect = (np.arange(T) >= self.onset_step).astype(np.int8)
            if not np.array_equal(labels, expect):
                raise self._fail(
                    "labels", f"are not 1 exactly from onset_step={self.onset_step} on"
                )
            if self.failure == NOMINAL:
                raise self._fail("failure", "is 'nominal' but onset_step is set")
        for field, width in (("world_positions", 3), ("actions", None), ("proprio", None)):
            if getattr(self, field) is None:
                continue
            arr = self._array(field, np.float64, 2 if width is None else 3)
            if arr.shape[0] != T:
                raise self._fail(field, f"has {arr.shape[0]} steps, positions have {T}")
            if width is not None and arr.shape[1:] != (C, width):
                raise self._fail(field, f"must have shape ({T}, {C}, {width}), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise self._fail(field, "has non-finite values")
        try:
            meta = json.loads(json.dumps(dict(self.meta)))
        except (TypeError, ValueError) as exc:
            raise self._fail("meta", f"is not JSON-serialisable ({exc})") from None
        object.__setattr__(self, "meta", meta)

    # ------------------------------------------------------------------ views
    @property
    def T(self) -> int:
        """Number of steps."""
        return int(self.positions.shape[0])

    @property
    def C(self) -> int:
        """Number of entities."""
        return len(self.entity_names)

    @property
    def normalized_positions(self) -> np.ndarray:
        """(T, C, 2) positions divided by the image (W, H), so in [0, 1] inside the image."""
        H, W = self.image_size
        return self.positions / np.array([W, H], dtype=np.float64)

    @property
    def is_failure(self) -> bool:
        return self.onset_step is not None

    @property
    def affected(self) -> tuple[str, ...]:
        """Entities the failure acts on, ``meta["injection"]["affected"]`` (issue #22).

        Empty when none is recorded: nominal and benign episodes, a prefix cut before the
        onset, and episodes read from foreign formats (their readers record no injection).
        """
        inj = self.meta.get("injection")
        if self.onset_step is None or not isinstance(inj, Mapping):
            return ()
        return tuple(str(n) for n in inj.get("affected") or ())

    def prefix(self, t: int) -> Episode:
        """The episode's first ``t`` steps (1 <= t <= T); labels and onset are cut to match."""
        if not 1 <= t <= self.T:
            raise self._fail("prefix", f"length {t} is outside [1, {self.T}]")
        onset = self.onset_step if self.onset_step is not None and self.onset_step < t else None
        return dataclasses.replace(
            self,
            positions=self.positions[:t],
            valid=self.valid[:t],
            labels=self.labels[:t],
            onset_step=onset,
            failure=self.failure if onset is not None else NOMINAL,
            world_positions=None if self.world_positions is None else self.world_positions[:t],
            actions=None if self.actions is None else self.actions[:t],
            proprio=None if self.proprio is None else self.proprio[:t],
        )

    def video_path(self) -> Path | None:
        """The episode's RGB mp4 (``meta["video"]``, resolved against ``root``), if it exists."""
        v = self.meta.get("video")
        if not isinstance(v, str) or not v:
            return None
        p = Path(v)
        if not p.is_absolute() and self.root is not None:
            p = Path(self.root) / p
        return p if p.is_file() else None

    def replace(self, **changes: Any) -> Episode:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def digest(self) -> str:
        """sha256 over the task, entity list and every array (a content fingerprint)."""
        h = hashlib.sha256()
        h.update(json.dumps([self.task, list(self.entity_names), list(self.image_size)]).encode())
        for field in ARRAY_FIELDS:
            arr = getattr(self, field)
            h.update(field.encode())
            if arr is None:
                h.update(b"none")
                continue
            canon = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
            h.update(str(canon.shape).encode())
            h.update(canon.tobytes())
        return h.hexdigest()

    def summary(self) -> dict[str, Any]:
        """The manifest row of ``watchdog info``."""
        return {
            "episode_id": self.episode_id,
            "task": self.task,
            "failure": self.failure,
            "benign": list(self.benign),
            "onset_step": self.onset_step,
            "affected": list(self.affected),
            "T": self.T,
            "fps": self.fps,
            "seed": self.seed,
            "sha256": self.digest(),
        }


def check_same_entities(
    episodes: Sequence[Episode], what: str = "episodes"
) -> tuple[str, tuple[str, ...]]:
    """Return the common (task, entity_names) of ``episodes`` or raise naming the odd one out."""
    if not episodes:
        raise EpisodeError(f"{what}: no episodes given")
    first = episodes[0]
    for ep in episodes[1:]:
        if ep.task != first.task or ep.entity_names != first.entity_names:
            raise EpisodeError(
                f"{what}: episode {ep.episode_id!r} has task {ep.task!r} entities "
                f"{list(ep.entity_names)}, expected {first.task!r} {list(first.entity_names)}"
            )
    return first.task, first.entity_names


#: Causal placeholder of an entity before its first valid step (and of one never seen): the
#: image origin, flagged invalid. Zeros are what the live paths always used; any constant would
#: do, because no detector reads a position where ``valid`` is False (check_detector enforces it).
PLACEHOLDER = 0.0


def forward_fill(positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The one causal fill rule of every path (loaders, perception, rollout, online monitor).

    Position ``[t, c]`` of the output depends only on steps ``0..t`` of entity c:

    * at a valid step, the observed position;
    * after a gap opens, the last valid position, held (paper B.1's forward fill);
    * before the first valid step (and throughout for an entity never seen),
      :data:`PLACEHOLDER` (zeros). Those steps stay flagged invalid.

    Departure from the paper (B.1): the paper back-fills a leading gap and interpolates an
    interior gap once the entity reappears; both use steps after t, so an offline score
    would see information a live monitor never has. The offline interpolation survives only
    as :func:`watchdog.perception.tracks.interpolate_gaps`, for plots.

    Whatever ``positions`` holds at invalid steps (NaN, stale or future values) is ignored.
    :class:`CausalFill` applies the same rule one step at a time.

    Args:
        positions: (T, C, 2), may hold NaN where invalid.
        valid: (T, C) bool.

    Returns:
        (T, C, 2) float64, finite wherever the valid positions are.
    """
    pos = np.asarray(positions, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    T, C = valid.shape
    idx = np.where(valid, np.arange(T)[:, None], -1)  # (T, C) last valid step so far, -1: none
    np.maximum.accumulate(idx, axis=0, out=idx)
    out = pos[np.maximum(idx, 0), np.arange(C)[None, :]]  # (T, C, 2)
    out[idx < 0] = PLACEHOLDER
    return out


class CausalFill:
    """:func:`forward_fill` one step at a time (the online monitor's and the rollout's view).

    Example::

        fill = CausalFill(C)
        for t in range(T):
            pos_t = fill.update(raw[t], valid[t])  # == forward_fill(raw, valid)[t]
    """

    def __init__(self, n_entities: int) -> None:
        self._last = np.full((int(n_entities), 2), PLACEHOLDER)

    def update(self, positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Step t: (C, 2) positions (NaN allowed where invalid), (C,) valid -> (C, 2) filled."""
        v = np.asarray(valid, dtype=bool)
        self._last = np.where(v[:, None], np.asarray(positions, dtype=np.float64), self._last)
        return self._last.copy()
