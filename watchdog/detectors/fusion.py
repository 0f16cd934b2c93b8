"""Detector fusion: several detectors' scores, standardised on out-of-fold nominal data, combined.

No single detector is sensitive to every failure mode and quiet on every benign variation
(issue 16): TPC's scene frame ignores a camera shift that a learned window model flags, while
the learned model catches drops TPC misses. ``fuse`` scores an episode with each member and
combines the members' standardised scores into one causal score, which is then calibrated as
one detector (:mod:`watchdog.calibration.conformal`), so the conformal guarantee covers the fused score.

Standardisation (why out-of-fold): a member scored on its own training episodes is optimistic
(TPC's nearest expert *is* the episode, score ~0), so location and scale estimated in-sample
would be too small. ``fit`` splits the training episodes into K folds, fits a clone of each
member on K − 1 folds and scores the held-out fold; the out-of-fold (OOF) traces of all
training episodes give, per member m,

* location ``μ_m`` = median of its OOF step scores,
* scale ``σ_m`` = the ``peak_quantile`` (0.9) quantile of its OOF per-episode maxima − ``μ_m``
  (floored),

so ``z_m = (s_m − μ_m) / σ_m`` is 0 at a typical nominal step and 1 at the nominal episode
peak that only one episode in ten exceeds. The conformal threshold of a maximum lives in that
upper tail, so scaling by it (not by a typical peak) keeps a member with rare large nominal
spikes from setting the fused threshold alone and silencing the others.
Each member is then refitted on all training episodes. The fused score is ``max_m z_m``
(``combine="max"``) or ``Σ_m z_m`` (``"sum"``). Standardisation is a fixed affine map per
member, so the fused score is causal whenever the members are, and its stream is the members'
streams combined step by step.

Spelling: ``make_detector("fuse", members=["tpc:scene", "logpzo"], combine="max")``, or as a
preset, ``fuse:tpc:scene+gnnt:cpu+logpzo`` (members joined by ``+``, each ``name`` or
``name:preset``; an optional ``@sum`` / ``@max`` suffix picks the combination), which the CLI
(``--detector fuse --preset tpc:scene+logpzo``) and the benchmark (``name:preset`` specs) pass
to :meth:`FusionDetector.from_preset` unchanged.

Attribution (issue #22, ``entity_scores``): through the members, standardised as the fused
score is. Member m's entity row ``a_m(t)`` (its own attribution, summing to ``s_m(t)`` or, for
GnnT's max, setting it) maps to ``(a_m(t) − μ_m / C) / σ_m``, which sums to ``z_m(t)``; the
fused row is the row of the member that sets ``max_m z_m(t)`` (``combine="max"``, first member
on ties) or the sum of the members' rows (``"sum"``), so for sum-decomposable members the
fused rows sum to the fused score. The fusion attributes only when *every* member does
(:meth:`FusionDetector.can_attribute`): an attribution that skipped the member driving the
alarm would be faked. The fused stream exposes the row as ``entity_scores_``. Values can be
negative (the location offset), equally for every entity, so rankings are unchanged by it.

Saved models hold each member in ``MODEL/member_<i>/`` (its own detector.json and arrays), and
the fusion's ``μ``, ``σ`` and out-of-fold fused training traces (the reference of
``band="progress"``, so ``watchdog calibrate`` needs no refit) in ``MODEL/arrays.npz``; no
pickle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, Self, cast

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError, UnknownNameError, WatchdogError
from watchdog.detectors.base import BaseDetector, Detector, StreamScorer, stream_entity_scores
from watchdog.detectors.registry import DETECTOR_MODULES, load_detector, make_detector

COMBINES = ("max", "sum")
Combine = Literal["max", "sum"]
FUSION_NAME = "fuse"


# ---------------------------------------------------------------------------- spec parsing
def parse_member(spec: str) -> tuple[str, str | None]:
    """``"name"`` or ``"name:preset"`` -> (name, preset); unknown names raise one line."""
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"fuse: a member must be a detector name, got {spec!r}")
    name, _, preset = spec.strip().partition(":")
    if name == FUSION_NAME:
        raise ConfigError(f"fuse: member {spec!r} is itself a fusion; nest members flat instead")
    if name not in DETECTOR_MODULES:
        raise UnknownNameError(
            f"fuse: unknown member detector {name!r} in {spec!r}; known: "
            f"{', '.join(n for n in DETECTOR_MODULES if n != FUSION_NAME)}"
        )
    if ":" in preset or "+" in preset:
        raise ConfigError(f"fuse: member {spec!r} must be 'name' or 'name:preset'")
    return name, preset or None


def parse_fusion_preset(text: str) -> tuple[list[str], Combine | None]:
    """``"tpc:scene+gnnt:cpu+logpzo[@sum]"`` -> (member specs, combine or None)."""
    body, at, combine = text.partition("@")
    if at and combine not in COMBINES:
        raise ConfigError(
            f"fuse: unknown combination {combine!r} in {text!r}; use @{' or @'.join(COMBINES)}"
        )
    members = [m.strip() for m in body.split("+")]
    for m in members:
        parse_member(m)
    return members, (cast(Combine, combine) if at else None)


def parse_detector_spec(spec: str) -> tuple[str, str | None]:
    """A benchmark/CLI detector spec -> (registry name, preset).

    ``"tpc"`` -> ("tpc", None); ``"tpc:scene"`` -> ("tpc", "scene"); ``"fuse:a+b:p"`` ->
    ("fuse", "a+b:p"), i.e. the first ``:`` splits, as ``watchdog.evaluation.benchmark.parse_detector``
    does, so existing call sites need no change; this one also checks fusion members.
    """
    name, _, preset = spec.partition(":")
    if name == FUSION_NAME and preset:
        parse_fusion_preset(preset)
    return name, preset or None


def _make_member(spec: str, params: dict[str, Any] | None) -> Detector:
    name, preset = parse_member(spec)
    return make_detector(name, preset=preset, **(params or {}))


# ---------------------------------------------------------------------------- out of fold
def fold_indices(n: int, n_folds: int) -> list[np.ndarray]:
    """K interleaved folds of ``range(n)`` (episode i in fold i mod K): deterministic, balanced."""
    return [np.arange(k, n, n_folds) for k in range(n_folds)]


def out_of_fold_scores(
    detector: Detector, episodes: Sequence[Episode], n_folds: int = 3
) -> list[np.ndarray]:
    """(T_i,) score of each episode by a clone of ``detector`` fitted on the other folds.

    Nominal traces for :class:`~watchdog.calibration.conformal.ConformalCalibrator`'s
    ``reference_scores`` (``band="progress"``) and for fusion's standardisation: they are
    not the calibration split, and unlike in-sample scores they are not optimistic.
    ``detector`` itself is not fitted or changed.
    """
    episodes = list(episodes)
    if not _is_int(n_folds) or n_folds < 2:
        raise ConfigError(f"n_folds must be an integer >= 2, got {n_folds!r}")
    if len(episodes) < n_folds:
        raise ConfigError(
            f"out-of-fold scores with n_folds={n_folds} need at least {n_folds} episodes, "
            f"got {len(episodes)}"
        )
    out: list[np.ndarray | None] = [None] * len(episodes)
    for held in fold_indices(len(episodes), n_folds):
        rest = set(held.tolist())
        det = detector.clone().fit([ep for i, ep in enumerate(episodes) if i not in rest])
        for i in held:
            out[int(i)] = det.score(episodes[int(i)])
    return [s for s in out if s is not None]


def reference_scores(
    detector: Detector, episodes: Sequence[Episode], n_folds: int = 3
) -> list[np.ndarray]:
    """Nominal reference traces for ``band="progress"``, from the training episodes.

    A fitted fusion detector kept its members' out-of-fold traces from ``fit``; they are
    reused, standardised and combined (``oof_scores_``, same episodes, no refit). Any other
    detector is refitted per fold (:func:`out_of_fold_scores`, K fits).
    """
    oof = getattr(detector, "oof_scores_", None)
    if oof is not None and len(oof) == len(episodes):
        return list(oof)
    return out_of_fold_scores(detector, episodes, n_folds)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# ---------------------------------------------------------------------------- detector
class _FusionStream:
    """The members' streams, standardised and combined per step (equal to ``score``)."""

    def __init__(self, det: FusionDetector, template: Episode) -> None:
        self.det = det
        self.streams: list[StreamScorer] = [m.stream(template) for m in det.members_]
        self._last: np.ndarray | None = None

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        s = np.array([st.update(positions, valid) for st in self.streams], dtype=np.float64)
        self._last = s
        return float(self.det._combine(s[:, None])[0])

    @property
    def entity_scores_(self) -> np.ndarray | None:
        """(C,) fused attribution of the last step (members' rows, read when asked)."""
        if self._last is None or not self.det.can_attribute():
            return None
        rows = [stream_entity_scores(st) for st in self.streams]
        if any(r is None for r in rows):
            return None
        a = np.stack([r for r in rows if r is not None])[:, None]  # (M, 1, C)
        return self.det._combine_entities(self._last[:, None], a)[0]


class FusionDetector(BaseDetector):
    """Fusion of detectors: out-of-fold standardised member scores, combined (module docstring).

    Args:
        members: Member specs, each ``"name"`` or ``"name:preset"`` (registry names).
        combine: ``"max"`` (any member far above its nominal peak alarms) or ``"sum"``.
        n_folds: K of the out-of-fold standardisation (K + 1 fits per member).
        member_params: Optional constructor parameters per member spec, e.g.
            ``{"logpzo": {"progress": False}}``.
        peak_quantile: Quantile of the OOF episode maxima that maps to z = 1, in (0, 1).
        scale_floor: σ_m is at least this fraction of ``|μ_m|`` plus 1e-9, so a member that
            is constant on nominal data cannot divide by ~0.

    Attributes:
        members_: The fitted member detectors (on all training episodes).
        location_: (M,) μ_m.
        scale_: (M,) σ_m.
        oof_scores_: (T_i,) fused out-of-fold score of each training episode (saved with the
            model): nominal reference traces for ``band="progress"``.
    """

    name: ClassVar[str] = FUSION_NAME

    members_: list[Detector]
    location_: np.ndarray
    scale_: np.ndarray
    oof_scores_: list[np.ndarray]

    def __init__(
        self,
        members: Sequence[str] = ("tpc:scene", "ap-rms"),
        combine: Combine = "max",
        n_folds: int = 3,
        member_params: dict[str, dict[str, Any]] | None = None,
        peak_quantile: float = 0.9,
        scale_floor: float = 1e-3,
    ) -> None:
        self.members = members
        self.combine = combine
        self.n_folds = n_folds
        self.member_params = member_params
        self.peak_quantile = peak_quantile
        self.scale_floor = scale_floor

    @classmethod
    def from_preset(cls, preset: str, **params: Any) -> Self:
        """``preset`` is the member list: ``"tpc:scene+gnnt:cpu+logpzo"`` (``@sum`` optional)."""
        members, combine = parse_fusion_preset(preset)
        kw: dict[str, Any] = {"members": members}
        if combine is not None:
            kw["combine"] = combine
        return cls(**(kw | params))

    # ------------------------------------------------------------ params
    def _member_specs(self) -> list[str]:
        if isinstance(self.members, str) or not isinstance(self.members, Sequence):
            raise ConfigError(
                f"fuse: members must be a list of detector specs, got {self.members!r}"
            )
        specs = list(self.members)
        if not specs:
            raise ConfigError("fuse: members is empty; give at least one detector spec")
        for s in specs:
            parse_member(s)
        if len(set(specs)) != len(specs):
            raise ConfigError(f"fuse: duplicate members in {specs}")
        return specs

    def _validate(self) -> list[str]:
        specs = self._member_specs()
        if self.combine not in COMBINES:
            raise ConfigError(f"fuse: combine must be one of {COMBINES}, got {self.combine!r}")
        if not _is_int(self.n_folds) or self.n_folds < 2:
            raise ConfigError(f"fuse: n_folds must be an integer >= 2, got {self.n_folds!r}")
        extra = sorted(set(self.member_params or {}) - set(specs))
        if extra:
            raise ConfigError(f"fuse: member_params for {extra}, which are not members {specs}")
        if not (isinstance(self.peak_quantile, int | float) and 0 < self.peak_quantile < 1):
            raise ConfigError(f"fuse: peak_quantile must be in (0, 1), got {self.peak_quantile!r}")
        if not (isinstance(self.scale_floor, int | float) and self.scale_floor > 0):
            raise ConfigError(f"fuse: scale_floor must be > 0, got {self.scale_floor!r}")
        return specs

    def _new_member(self, spec: str) -> Detector:
        return _make_member(spec, (self.member_params or {}).get(spec))

    # ------------------------------------------------------------ fit / score
    def _fit(self, episodes: list[Episode]) -> None:
        specs = self._validate()
        if len(episodes) < self.n_folds:
            raise ConfigError(
                f"fuse: n_folds={self.n_folds} needs at least {self.n_folds} training episodes, "
                f"got {len(episodes)}"
            )
        loc, scale, members, oofs = [], [], [], []
        for spec in specs:
            member = self._new_member(spec)
            oof = out_of_fold_scores(member, episodes, self.n_folds)
            mu, sigma = self._standardisation(oof)
            loc.append(mu)
            scale.append(sigma)
            oofs.append(oof)
            members.append(member.fit(episodes))
        self.members_ = members
        self.location_ = np.asarray(loc, dtype=np.float64)
        self.scale_ = np.asarray(scale, dtype=np.float64)
        self.oof_scores_ = [self._combine(np.stack(per_ep)) for per_ep in zip(*oofs, strict=True)]

    def _standardisation(self, oof: list[np.ndarray]) -> tuple[float, float]:
        """(μ, σ) of one member from its out-of-fold nominal traces."""
        mu = float(np.median(np.concatenate(oof)))
        peak = float(np.quantile([s.max() for s in oof], float(self.peak_quantile)))
        floor = float(self.scale_floor) * abs(mu) + 1e-9
        return mu, max(peak - mu, floor)

    def _combine(self, s: np.ndarray) -> np.ndarray:
        """(M, T) member scores -> (T,) fused score."""
        z = (s - self.location_[:, None]) / self.scale_[:, None]
        return z.max(0) if self.combine == "max" else z.sum(0)

    def _combine_entities(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(M, T) member scores and (M, T, C) member rows -> (T, C) fused rows (module doc)."""
        C = a.shape[-1]
        loc, scale = self.location_[:, None, None], self.scale_[:, None, None]
        za = (a - loc / C) / scale  # (M, T, C), each member's row summing to its z_m
        if self.combine == "sum":
            return za.sum(0)
        z = (s - self.location_[:, None]) / self.scale_[:, None]  # (M, T)
        top = z.argmax(0)  # the member that sets max_m z_m (first on ties)
        return za[top, np.arange(za.shape[1])]

    supports_entity_scores: ClassVar[bool] = True

    def can_attribute(self) -> bool:
        """True when every member attributes (fitted members, else the members' classes)."""
        members = getattr(self, "members_", None)
        if members is not None:
            return all(m.can_attribute() for m in members)
        try:
            return all(self._new_member(spec).can_attribute() for spec in self._member_specs())
        except WatchdogError:  # an invalid spec fails in fit with its own message
            return False

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        s = np.stack([m.score(episode) for m in self.members_])
        a = np.stack([m.entity_scores(episode) for m in self.members_])
        return self._combine_entities(s, a)

    def member_scores(self, episode: Episode) -> np.ndarray:
        """(M, T) standardised member scores z_m (which member drives an alarm)."""
        self._check_episode(episode)
        s = np.stack([m.score(episode) for m in self.members_])
        return (s - self.location_[:, None]) / self.scale_[:, None]

    def _score(self, episode: Episode) -> np.ndarray:
        return self._combine(np.stack([m.score(episode) for m in self.members_]))

    def stream(self, template: Episode) -> _FusionStream:
        """Members' streams combined; equal to ``score`` when each member's stream is."""
        self._check_episode(template)
        return _FusionStream(self, template)

    # ------------------------------------------------------------ persistence
    def _state(self) -> dict[str, np.ndarray]:
        return {
            "location": self.location_,
            "scale": self.scale_,
            "oof_scores": np.concatenate(self.oof_scores_),  # ragged: flat + lengths
            "oof_lengths": np.array([s.size for s in self.oof_scores_], dtype=np.int64),
        }

    def _write_payload(self, directory: Path) -> None:
        super()._write_payload(directory)
        for i, m in enumerate(self.members_):
            m.save(directory / f"member_{i}")

    def _read_payload(self, directory: Path) -> None:
        super()._read_payload(directory)
        specs = self._validate()
        members: list[Detector] = []
        for i, spec in enumerate(specs):
            sub = directory / f"member_{i}"
            m = load_detector(sub)
            name, _ = parse_member(spec)
            if m.name != name:
                raise DatasetError(f"{sub}: holds detector {m.name!r}, but member {i} is {spec!r}")
            members.append(m)
        self.members_ = members

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        M = len(self._member_specs())
        for key in ("location", "scale"):
            a = arrays.get(key)
            if a is None or a.shape != (M,) or not np.isfinite(a).all():
                raise DatasetError(f"fuse: fitted array {key!r} must be {M} finite numbers")
        if not (arrays["scale"] > 0).all() or not math.isfinite(float(arrays["scale"].sum())):
            raise DatasetError("fuse: fitted array 'scale' must be positive")
        self.location_ = np.asarray(arrays["location"], dtype=np.float64)
        self.scale_ = np.asarray(arrays["scale"], dtype=np.float64)
        flat, lengths = arrays.get("oof_scores"), arrays.get("oof_lengths")
        if (
            flat is None
            or lengths is None
            or flat.ndim != 1
            or lengths.ndim != 1
            or (lengths < 1).any()
            or int(lengths.sum()) != flat.size
        ):
            raise DatasetError("fuse: fitted arrays 'oof_scores'/'oof_lengths' are inconsistent")
        self.oof_scores_ = np.split(np.asarray(flat, dtype=np.float64), np.cumsum(lengths)[:-1])
