"""Split-conformal thresholds on per-episode maxima (paper §3.4, B.4), with bands and persistence.

Calibrate on scores, not on models (crepes' design): the calibrator only sees the score traces
of held-out nominal episodes. Each trace ``S`` (T,) is mapped to a *statistic* ``W`` (T,) by a
fixed, causal transform; for each calibration episode i it takes ``M_i = max_t W_t``, and the
threshold is the ``k = ⌈(n + 1)(1 − α)⌉``-th smallest of those n maxima (the finite-sample
conformal rank). A step alarms when ``W_t > η``.

Why the bound holds, whatever the transform: if the transform ``S -> W`` is fixed before the
calibration split is looked at (it may depend on other data, never on the calibration
traces), then ``M_1, ..., M_n`` and the maximum ``M`` of a new nominal episode are exchangeable
whenever the episodes are, so ``P(M > η) = P(∃t: W_t > η) <= α``: the false-alarm guarantee
holds over the whole rollout, not one step. Ties and the strict ``>`` only make it
conservative. For continuous scores it is also nearly tight: ``P(M > η) >= α − 1/(n + 1)``.

The transform has two parts:

* the **band** (``band=``):

  - ``"max"`` (default, the paper's B.4.2): ``Z_t = S_t``, one flat threshold;
  - ``"progress"``: ``Z_t = (S_t − μ(t)) / σ(t)``, a one-sided upper band that follows the
    episode. ``μ`` and ``σ`` are the median and a robust upper spread (``q_hi − median``) of
    *reference* nominal scores at the same time since start, pooled over a window of
    neighbouring steps, estimated on traces **other than the calibration split** (e.g. the
    training split's out-of-fold scores, :func:`watchdog.detectors.fusion.out_of_fold_scores`).
    Time since start (the step index, or seconds when ``fps`` is known) is known online;
    ``t / T`` is not, since T is only known at the end. Beyond the reference horizon the band
    holds its last value. ``σ`` is floored at a fraction of the pooled spread, so a stretch
    where every reference score is equal (warm-up zeros) cannot divide by ~0. Only an upper
    band is used (FAIL-Detect's time-varying CP band, the anchor of this one, also builds a
    lower bound, and a sign error there is the pitfall issue 16 warns of): a score below
    nominal is never anomalous here, so there is no lower bound to get wrong.

* the **persistence** rule (``persist=k``, ``persist_window=n``, default n = k): ``W_t`` is
  the k-th largest of ``Z`` over the last n steps ``t−n+1..t``, so ``W_t > η`` exactly when at
  least k of the last n standardised scores exceed η (with n = k: k consecutive steps above
  the band, ``W_t = min(Z_{t−k+1..t})``). Steps before the start count as never above the
  band: while fewer than k steps exist no alarm is possible, so the first steps cannot alarm
  on a single warm-up spike; ``W_t`` is then reported as ``floor_``, the smallest statistic
  seen on the calibration traces (finite, and <= η since η is one of their maxima).
  ``persist=1`` gives ``W = Z``.

Both are causal (``W_t`` uses ``S_0..S_t`` and the step index only), so
:meth:`ConformalCalibrator.stream` reproduces :meth:`ConformalCalibrator.statistic` exactly,
one step at a time, and the online monitor can use it.

If ``k > n`` no finite threshold gives the guarantee: η = +inf (never alarm) and a warning says
how many calibration episodes α needs.

For the diagnostic of where the threshold comes from (issue 16, item 1), the calibrator keeps,
for each calibration episode in fit order, the step of its maximum statistic and its value
(``peak_steps_``, ``peak_values_``); :func:`calibration_peaks` attaches the controller phase
and the handled object from each episode's ``meta["events"]`` (:func:`step_phases`).
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal, Self

import numpy as np

from watchdog.core.errors import ConfigError, DatasetError, NotFittedError

BANDS = ("max", "progress")
Band = Literal["max", "progress"]


def min_calibration_size(alpha: float) -> int:
    """Smallest n with ⌈(n + 1)(1 − α)⌉ <= n, i.e. n >= (1 − α) / α."""
    return math.ceil((1 - alpha) / alpha - 1e-12)


def conformal_rank(n: int, alpha: float) -> int:
    """The 1-based rank ``k = ⌈(n + 1)(1 − α)⌉`` of the threshold among n sorted maxima."""
    return math.ceil((n + 1) * (1 - float(alpha)) - 1e-12)


def _trace(s: Any, what: str, i: int) -> np.ndarray:
    a = np.asarray(s, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ConfigError(
            f"{what} score trace {i} must be a non-empty 1-D array, got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ConfigError(f"{what} score trace {i} has non-finite values")
    return a


def kth_largest_windows(z: np.ndarray, k: int, n: int) -> np.ndarray:
    """(T,) -> (T,): the k-th largest of ``z[t−n+1..t]``, steps before 0 counting as −inf."""
    if k == 1 and n == 1:
        return z.copy()
    padded = np.concatenate([np.full(n - 1, -np.inf), z])
    windows = np.lib.stride_tricks.sliding_window_view(padded, n)  # (T, n)
    return np.sort(windows, axis=1)[:, n - k]


class ConformalCalibrator:
    """One-sided conformal band on episode maxima of a (banded, persistent) statistic.

    Args:
        alpha: Tolerated episode-level false-alarm rate, in (0, 1).
        band: ``"max"`` (flat threshold on the raw score, B.4.2) or ``"progress"`` (scores
            standardised by a time-varying nominal location and scale; needs
            ``reference_scores`` at fit).
        persist: k, the number of steps above the band an alarm needs (1: the paper's rule).
        persist_window: n >= k: alarm when k of the last n steps are above the band (None: n = k,
            k consecutive steps).
        smooth_steps: Half-width h of the time window pooled for μ(t) and σ(t), in reference
            steps (None: a quarter second when ``fps`` is given, else 5 steps).
        scale_quantile: Upper quantile q_hi of the spread ``σ = q_hi − median``, in (0.5, 1).
        scale_floor: σ is at least this fraction of the pooled (all steps) reference spread.
        min_reference: The band's horizon ends where fewer than
            ``min(R, max(min_reference, R / 4))`` of the R reference traces are still running;
            beyond it the last value is held.

    Attributes:
        threshold_: η; a step alarms when ``statistic > η`` (strict, B.4.3).
        n_: Number of calibration episodes.
        rank_: The rank k used (1-based); ``k > n`` gives η = +inf.
        calibration_maxima_: (n,) sorted per-episode maxima of the statistic.
        floor_: The statistic's value while fewer than k steps exist: the smallest value on
            the calibration traces (<= η, so it never alarms).
        peak_steps_: (n,) int, per calibration episode (fit order), the step of its maximum
            statistic (the first such step); None when loaded from a file that predates it.
        peak_values_: (n,) that maximum; None likewise.
        fps_: Frame rate of the reference steps (None: band indexed by step only).
        band_location_: (G,) μ per reference step (``band="progress"``; None for ``"max"``).
        band_scale_: (G,) σ per reference step, floored (None for ``"max"``).
        n_reference_: Number of reference traces behind the band (0 for ``"max"``).
    """

    threshold_: float
    n_: int
    rank_: int
    calibration_maxima_: np.ndarray
    floor_: float
    peak_steps_: np.ndarray | None
    peak_values_: np.ndarray | None
    fps_: float | None
    band_location_: np.ndarray | None
    band_scale_: np.ndarray | None
    n_reference_: int

    def __init__(
        self,
        alpha: float = 0.05,
        band: Band = "max",
        persist: int = 1,
        persist_window: int | None = None,
        smooth_steps: int | None = None,
        scale_quantile: float = 0.9,
        scale_floor: float = 0.1,
        min_reference: int = 3,
    ) -> None:
        self.alpha = alpha
        self.band = band
        self.persist = persist
        self.persist_window = persist_window
        self.smooth_steps = smooth_steps
        self.scale_quantile = scale_quantile
        self.scale_floor = scale_floor
        self.min_reference = min_reference

    # ------------------------------------------------------------------ params
    def get_params(self) -> dict[str, Any]:
        return {
            "alpha": self.alpha,
            "band": self.band,
            "persist": self.persist,
            "persist_window": self.persist_window,
            "smooth_steps": self.smooth_steps,
            "scale_quantile": self.scale_quantile,
            "scale_floor": self.scale_floor,
            "min_reference": self.min_reference,
        }

    @property
    def effective_window(self) -> int:
        """n, the persistence window actually used."""
        return int(self.persist if self.persist_window is None else self.persist_window)

    def _check_params(self) -> None:
        for key in ("alpha", "scale_quantile", "scale_floor"):
            v = getattr(self, key)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not math.isfinite(v):
                raise ConfigError(f"{key} must be a finite number, got {v!r}")
        if not 0.0 < float(self.alpha) < 1.0:
            raise ConfigError(f"alpha must be in (0, 1), got {self.alpha}")
        if self.band not in BANDS:
            raise ConfigError(f"band must be one of {', '.join(BANDS)}; got {self.band!r}")
        if not _is_int(self.persist) or self.persist < 1:
            raise ConfigError(f"persist must be an integer >= 1, got {self.persist!r}")
        w = self.persist_window
        if w is not None and (not _is_int(w) or w < self.persist):
            raise ConfigError(
                f"persist_window must be an integer >= persist ({self.persist}), got {w!r}"
            )
        if self.smooth_steps is not None and (
            not _is_int(self.smooth_steps) or self.smooth_steps < 0
        ):
            raise ConfigError(f"smooth_steps must be an integer >= 0, got {self.smooth_steps!r}")
        if not 0.5 < float(self.scale_quantile) < 1.0:
            raise ConfigError(f"scale_quantile must be in (0.5, 1), got {self.scale_quantile}")
        if not float(self.scale_floor) > 0.0:
            raise ConfigError(f"scale_floor must be > 0, got {self.scale_floor}")
        if not _is_int(self.min_reference) or self.min_reference < 1:
            raise ConfigError(f"min_reference must be an integer >= 1, got {self.min_reference!r}")

    # ------------------------------------------------------------------ fit
    def fit(
        self,
        scores: Sequence[np.ndarray],
        reference_scores: Sequence[np.ndarray] | None = None,
        fps: float | None = None,
    ) -> Self:
        """Fit on the score traces of nominal calibration episodes.

        Args:
            scores: (T_i,) score traces of the n calibration episodes.
            reference_scores: (T_j,) nominal score traces, disjoint from the calibration split
                (e.g. out-of-fold training scores), for ``band="progress"``; ignored by
                ``band="max"``. Using the calibration traces here would void the guarantee.
            fps: Frame rate of the reference traces; with it, :meth:`statistic` can map an
                episode of another frame rate onto the band by seconds since start.
        """
        self._check_params()
        if len(scores) == 0:
            raise ConfigError("calibration needs at least one nominal episode, got none")
        traces = [_trace(s, "calibration", i) for i, s in enumerate(scores)]
        if fps is not None and not (math.isfinite(float(fps)) and float(fps) > 0):
            raise ConfigError(f"fps must be a positive number, got {fps!r}")
        self.fps_ = None if fps is None else float(fps)
        self.band_location_ = self.band_scale_ = None
        self.n_reference_ = 0
        if self.band == "progress":
            self._fit_band(reference_scores)
        short = [i for i, s in enumerate(traces) if s.size < self.persist]
        if short:
            raise ConfigError(
                f"calibration score trace {short[0]} has {traces[short[0]].size} steps, fewer "
                f"than persist={self.persist}: it could never alarm"
            )
        stats = [self._statistic(s, None) for s in traces]  # −inf before k steps exist
        self.floor_ = float(min(w[np.isfinite(w)].min() for w in stats))
        self.peak_steps_ = np.array([int(np.argmax(w)) for w in stats], dtype=np.int64)
        self.peak_values_ = np.array([w.max() for w in stats], dtype=np.float64)
        m = np.sort(self.peak_values_)
        n = m.size
        k = conformal_rank(n, self.alpha)
        self.n_, self.rank_, self.calibration_maxima_ = n, k, m
        if k > n:
            warnings.warn(
                f"alpha={self.alpha} needs at least {min_calibration_size(self.alpha)} calibration "
                f"episodes, got {n}: threshold set to +inf (no alarms)",
                stacklevel=2,
            )
            self.threshold_ = math.inf
        else:
            self.threshold_ = float(m[k - 1])
        return self

    def _fit_band(self, reference_scores: Sequence[np.ndarray] | None) -> None:
        """μ(t), σ(t) on reference traces: pooled median and upper spread per step."""
        if reference_scores is None or len(reference_scores) < 2:
            raise ConfigError(
                "band='progress' needs reference_scores: at least 2 nominal score traces other "
                "than the calibration split (e.g. out-of-fold training scores)"
            )
        refs = [_trace(s, "reference", i) for i, s in enumerate(reference_scores)]
        R, T_max = len(refs), max(s.size for s in refs)
        grid = np.full((R, T_max), np.nan)  # (R, T_max), NaN after each trace's end
        for i, s in enumerate(refs):
            grid[i, : s.size] = s
        alive = np.isfinite(grid).sum(0)  # (T_max,) traces still running at each step
        need = min(R, max(int(self.min_reference), math.ceil(R / 4)))
        G = int(np.flatnonzero(alive >= need).max()) + 1  # alive[0] == R >= need
        h = self._half_width()
        q = float(self.scale_quantile)
        loc, hi = np.empty(G), np.empty(G)
        for t in range(G):
            vals = grid[:, max(0, t - h) : t + h + 1]
            vals = vals[np.isfinite(vals)]
            loc[t] = np.median(vals)
            hi[t] = np.quantile(vals, q)
        pooled = grid[np.isfinite(grid)]
        p_med, p_hi = float(np.median(pooled)), float(np.quantile(pooled, q))
        eps = 1e-9 * max(1.0, abs(p_med), abs(p_hi))
        floor = max(float(self.scale_floor) * (p_hi - p_med), eps)
        self.band_location_ = loc
        self.band_scale_ = np.maximum(hi - loc, floor)
        self.n_reference_ = R

    def _half_width(self) -> int:
        if self.smooth_steps is not None:
            return int(self.smooth_steps)
        return max(1, round(0.25 * self.fps_)) if self.fps_ is not None else 5

    # ------------------------------------------------------------------ transform
    def _check(self) -> None:
        if not hasattr(self, "threshold_"):
            raise NotFittedError(
                "ConformalCalibrator is not fitted: call fit() on calibration scores first"
            )

    def _band_index(self, steps: np.ndarray, fps: float | None) -> np.ndarray:
        """Reference-grid index of each step (seconds since start when both rates are known)."""
        assert self.band_location_ is not None
        if fps is not None and self.fps_ is not None and float(fps) != self.fps_:
            steps = np.floor(steps * (self.fps_ / float(fps)) + 1e-9).astype(np.int64)
        return np.minimum(steps, self.band_location_.size - 1)

    def standardise(self, score: np.ndarray, fps: float | None = None) -> np.ndarray:
        """(T,) scores -> (T,) banded scores Z (the raw score for ``band="max"``)."""
        self._check()
        return self._standardise(np.asarray(score, dtype=np.float64), fps)

    def _standardise(self, s: np.ndarray, fps: float | None) -> np.ndarray:
        if self.band_location_ is None or self.band_scale_ is None:
            return s
        i = self._band_index(np.arange(s.size), fps)
        return (s - self.band_location_[i]) / self.band_scale_[i]

    def statistic(self, score: np.ndarray, fps: float | None = None) -> np.ndarray:
        """(T,) scores -> (T,) statistic W compared with η (``floor_`` while fewer than k steps).

        Args:
            score: A detector's score trace.
            fps: The episode's frame rate (only used by ``band="progress"`` fitted with fps).
        """
        self._check()
        w = self._statistic(np.asarray(score, dtype=np.float64), fps)
        return np.where(w == -np.inf, self.floor_, w)

    def _statistic(self, s: np.ndarray, fps: float | None) -> np.ndarray:
        if s.ndim != 1:
            raise ConfigError(f"score must be a 1-D array, got shape {s.shape}")
        return kth_largest_windows(
            self._standardise(s, fps), int(self.persist), self.effective_window
        )

    def decide(self, score: np.ndarray, fps: float | None = None) -> np.ndarray:
        """(T,) scores -> (T,) bool per-step decisions 1(W_t > η)."""
        return self.statistic(score, fps) > self.threshold_

    def first_alarm(self, score: np.ndarray, fps: float | None = None) -> int | None:
        """Index of the first step with W_t > η, or None."""
        d = self.decide(score, fps)
        return int(np.argmax(d)) if d.any() else None

    def stream(self, fps: float | None = None) -> CalibratorStream:
        """A causal, one-step-at-a-time form of :meth:`statistic` and :meth:`decide`."""
        self._check()
        return CalibratorStream(self, fps)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """JSON-able record; ``from_dict(to_dict())`` restores every field."""
        self._check()

        def arr(a: np.ndarray | None) -> list[Any] | None:
            return None if a is None else a.tolist()

        return {
            **self.get_params(),
            "alpha": float(self.alpha),
            "threshold": None if math.isinf(self.threshold_) else self.threshold_,
            "n": self.n_,
            "rank": self.rank_,
            "calibration_maxima": self.calibration_maxima_.tolist(),
            "floor": self.floor_,
            "peak_steps": arr(self.peak_steps_),
            "peak_values": arr(self.peak_values_),
            "fps": self.fps_,
            "band_location": arr(self.band_location_),
            "band_scale": arr(self.band_scale_),
            "n_reference": self.n_reference_,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ConformalCalibrator:
        """Restore a calibrator; a missing or ill-typed field raises one-line DatasetError.

        Files written before bands existed (alpha, threshold, n, rank, calibration_maxima only)
        load as ``band="max"``, ``persist=1``.
        """
        if not isinstance(d, Mapping):
            raise DatasetError(f"calibration: expected a JSON object, got {type(d).__name__}")
        r = _Reader(d)
        c = cls(
            alpha=r.number("alpha"),
            band=r.choice("band", BANDS, "max"),  # type: ignore[arg-type]
            persist=r.integer("persist", 1, default=1),
            persist_window=r.integer("persist_window", 1, nullable=True, default=None),
            smooth_steps=r.integer("smooth_steps", 0, nullable=True, default=None),
            scale_quantile=r.number("scale_quantile", default=0.9),
            scale_floor=r.number("scale_floor", default=0.1),
            min_reference=r.integer("min_reference", 1, default=3),
        )
        try:
            c._check_params()
        except ConfigError as exc:
            raise DatasetError(f"calibration: {exc}") from None
        threshold = r.number("threshold", nullable=True)
        c.threshold_ = math.inf if threshold is None else threshold
        c.n_ = r.integer("n", 1)
        c.rank_ = r.integer("rank", 1)
        if c.rank_ != conformal_rank(c.n_, c.alpha):
            raise DatasetError(
                f"calibration: field 'rank' is {c.rank_}, but n={c.n_} and alpha={c.alpha} give "
                f"{conformal_rank(c.n_, c.alpha)}"
            )
        c.calibration_maxima_ = r.floats("calibration_maxima", c.n_)
        lowest = float(c.calibration_maxima_.min())
        c.floor_ = r.number("floor", default=lowest)
        if c.floor_ > lowest:
            raise DatasetError(
                f"calibration: field 'floor' ({c.floor_}) must not exceed the smallest calibration "
                f"maximum ({lowest})"
            )
        c.peak_steps_ = r.ints("peak_steps", c.n_)
        c.peak_values_ = r.floats("peak_values", c.n_, optional=True)
        c.fps_ = r.number("fps", nullable=True, default=None, positive=True)
        c.n_reference_ = r.integer("n_reference", 0, default=0)
        if c.band == "progress":
            c.band_location_ = r.floats("band_location", None)
            c.band_scale_ = r.floats("band_scale", c.band_location_.size)
            if c.band_location_.size == 0 or not (c.band_scale_ > 0).all():
                raise DatasetError(
                    "calibration: field 'band_scale' must be a non-empty list of positive numbers"
                )
        else:
            c.band_location_ = c.band_scale_ = None
        return c


class CalibratorStream:
    """Online form of a fitted :class:`ConformalCalibrator` for one episode.

    ``update(score_t)`` returns ``(W_t, W_t > η)``; on the same steps the values equal
    ``calibrator.statistic(scores)`` exactly (same floating-point operations).
    """

    def __init__(self, calibrator: ConformalCalibrator, fps: float | None = None) -> None:
        self.cal = calibrator
        self.fps = fps
        self.t = 0
        self.k, self.n = int(calibrator.persist), calibrator.effective_window
        self._ring = np.full(self.n, -np.inf)  # the last n banded scores, oldest first

    def update(self, score: float) -> tuple[float, bool]:
        """Consume step t's detector score; return (statistic, alarm)."""
        cal = self.cal
        z = float(score)
        if cal.band_location_ is not None and cal.band_scale_ is not None:
            i = int(cal._band_index(np.array([self.t]), self.fps)[0])
            z = float((np.float64(z) - cal.band_location_[i]) / cal.band_scale_[i])
        self._ring[:-1] = self._ring[1:]
        self._ring[-1] = z
        w = z if self.n == 1 else float(np.sort(self._ring)[self.n - self.k])
        if w == -math.inf:  # fewer than k steps so far
            w = cal.floor_
        self.t += 1
        return w, bool(w > cal.threshold_)


# ---------------------------------------------------------------------------- field checks
def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


_MISSING = object()


class _Reader:
    """Typed access to a calibration record, one DatasetError line per bad field."""

    def __init__(self, d: Mapping[str, Any]) -> None:
        self.d = d

    def _get(self, key: str, default: Any) -> Any:
        if key in self.d:
            return self.d[key]
        if default is _MISSING:
            raise DatasetError(f"calibration: missing field {key!r}")
        return default

    def _bad(self, key: str, what: str) -> DatasetError:
        v = repr(self.d.get(key))
        return DatasetError(f"calibration: field {key!r} must be {what}, got {v[:60]}")

    def number(
        self,
        key: str,
        *,
        nullable: bool = False,
        default: Any = _MISSING,
        positive: bool = False,
    ) -> Any:
        v = self._get(key, default)
        if v is None and nullable:
            return None
        ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or (positive and not v > 0):
            what = (
                "a finite number" + (" > 0" if positive else "") + (" or null" if nullable else "")
            )
            raise self._bad(key, what)
        return float(v)

    def integer(self, key: str, lo: int, *, nullable: bool = False, default: Any = _MISSING) -> Any:
        v = self._get(key, default)
        if v is None and nullable:
            return None
        if not _is_int(v) or v < lo:
            raise self._bad(key, f"an integer >= {lo}" + (" or null" if nullable else ""))
        return int(v)

    def choice(self, key: str, options: Sequence[str], default: str) -> str:
        v = self._get(key, default)
        if v not in options:
            raise self._bad(key, f"one of {', '.join(options)}")
        return str(v)

    def _list(self, key: str, n: int | None, optional: bool) -> list[Any] | None:
        v = self._get(key, None if optional else _MISSING)
        if v is None and optional:
            return None
        if not isinstance(v, list):
            raise self._bad(key, "a list")
        if n is not None and len(v) != n:
            raise DatasetError(f"calibration: field {key!r} has {len(v)} entries, expected {n}")
        return v

    def floats(self, key: str, n: int | None, optional: bool = False) -> Any:
        v = self._list(key, n, optional)
        if v is None:
            return None
        if not all(isinstance(x, numbers.Real) and not isinstance(x, bool) for x in v):
            raise self._bad(key, "a list of numbers")
        a = np.asarray(v, dtype=np.float64)
        if not np.isfinite(a).all():
            raise self._bad(key, "a list of finite numbers")
        return a

    def ints(self, key: str, n: int) -> np.ndarray | None:
        v = self._list(key, n, optional=True)
        if v is None:
            return None
        if not all(_is_int(x) and x >= 0 for x in v):
            raise self._bad(key, "a list of integers >= 0")
        return np.asarray(v, dtype=np.int64)


# ---------------------------------------------------------------------------- diagnostics
#: Event (``meta["events"]`` of sim_tasks rollouts) -> the controller phase it starts.
#: task_start: approach/wait/descend/close; grasp: lift/carry(/lower); release: release,
#: retreat and the way home; drop: an injected drop mid-carry; done: the settle at the end.
PHASE_EVENTS = {
    "task_start": "reach",
    "grasp": "carry",
    "grasp_missed": "carry_empty",
    "release": "release",
    "drop": "dropped",
    "done": "done",
}


def step_phases(
    events: Sequence[Mapping[str, Any]] | None, T: int
) -> tuple[list[str], list[str | None]]:
    """Controller phase and handled object at each of T recorded frames.

    Args:
        events: An episode's ``meta["events"]``: dicts with ``event``, ``frame`` (the first
            frame that shows it) and ``obj``. Events not in :data:`PHASE_EVENTS` (injection
            marks) leave the phase unchanged. None or empty: every frame is ``"unknown"``.
        T: Number of frames.

    Returns:
        ``(phases, objects)``, each of length T; ``"start"`` before the first phase event.
    """
    if not events:
        return ["unknown"] * T, [None] * T
    phase: list[str] = ["start"] * T
    obj: list[str | None] = [None] * T
    marks = sorted(
        (int(e["frame"]), i, e)
        for i, e in enumerate(events)
        if e.get("event") in PHASE_EVENTS and isinstance(e.get("frame"), numbers.Integral)
    )
    for frame, _, e in marks:
        f = max(0, min(frame, T))
        name = PHASE_EVENTS[str(e["event"])]
        o = None if e.get("obj") is None else str(e["obj"])
        phase[f:] = [name] * (T - f)
        obj[f:] = [o] * (T - f)
    return phase, obj


def calibration_peaks(
    calibrator: ConformalCalibrator, episodes: Sequence[Any]
) -> list[dict[str, Any]]:
    """Where each calibration episode's maximum came from (the threshold diagnostic).

    Args:
        calibrator: Fitted on the scores of ``episodes``, in the same order.
        episodes: The calibration episodes (``episode_id``, ``T``, ``fps``, ``meta``).

    Returns:
        One record per episode: ``episode_id``, ``step``, ``time_s``, ``progress`` (step / (T−1),
        an offline quantity for plotting), ``value`` (the maximum statistic), ``phase`` and
        ``object`` (from ``meta["events"]``), and ``sets_threshold`` (value >= η).
    """
    calibrator._check()
    steps, values = calibrator.peak_steps_, calibrator.peak_values_
    if steps is None or values is None:
        raise ConfigError("calibration_peaks: this calibrator predates peak records; refit it")
    if len(episodes) != calibrator.n_:
        raise ConfigError(
            f"calibration_peaks: {len(episodes)} episodes given, the calibrator saw {calibrator.n_}"
        )
    out = []
    for ep, t, v in zip(episodes, steps.tolist(), values.tolist(), strict=True):
        phases, objs = step_phases(ep.meta.get("events"), ep.T)
        out.append(
            {
                "episode_id": ep.episode_id,
                "step": t,
                "time_s": t / ep.fps,
                "progress": t / max(ep.T - 1, 1),
                "value": v,
                "phase": phases[t] if t < ep.T else "unknown",
                "object": objs[t] if t < ep.T else None,
                "sets_threshold": bool(v >= calibrator.threshold_),
            }
        )
    return out
