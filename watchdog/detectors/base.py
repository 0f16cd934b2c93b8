"""The detector contract, a narrow base class, and ``check_detector``.

A Detector learns from nominal episodes only and maps an episode to a causal per-step failure
score (higher is more anomalous). ``score[t]`` may use steps ``0..t`` only (positions and
validity), and never a position at a step where the entity is invalid (that is a causal fill
placeholder, :func:`~watchdog.core.episode.forward_fill`, not an observation): the monitor calls
detectors online, and :func:`check_detector` enforces both, on the given episodes and on gap
variants of them (gymnasium's ``check_env`` spirit).

Attribution (issue #22): a detector whose score is built from per-entity terms also offers
``entity_scores(episode) -> (T, C)``, each entity's share of ``score[t]``, under the same causal
rules (steps ``0..t`` only, no placeholder read). Which detectors attribute, and how, is in each
one's docstring; ``supports_entity_scores`` (class) / :meth:`BaseDetector.can_attribute`
(instance) say whether one does, and :meth:`BaseDetector.entity_scores` raises
:class:`~watchdog.core.errors.NotAvailableError` where it does not (nothing is faked). The values are
finite everywhere: an entity not yet observed up to step t holds no evidence and gets 0 (the
detectors' per-entity terms are >= 0, so a placeholder never outranks an observed entity with
evidence); what an entity unobserved *at* t gets is its share of the score at t (TPC and the
trajectory baselines hold its running term, the prediction and window models count only
observed entries). Streams expose the last step's (C,) row as ``stream.entity_scores_``
(:func:`stream_entity_scores`), equal to ``entity_scores(episode)[t]``; ``update`` is unchanged.

Saved models are directories, loadable without pickle::

    MODEL/detector.json     name, format_version, task, entity_names, image_size, params
    MODEL/arrays.npz        fitted arrays (np.load with allow_pickle=False), or
    MODEL/weights.safetensors   for torch models
    MODEL/calibration.json  written by ``watchdog calibrate``
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np

from watchdog.core.episode import Episode, check_same_entities, forward_fill
from watchdog.core.errors import (
    CheckError,
    ConfigError,
    DatasetError,
    EntityMismatchError,
    NotAvailableError,
    NotFittedError,
    UnknownNameError,
    WatchdogError,
)
from watchdog.core.params import ModelHeader, validate
from watchdog.io.atomic import atomic_path, read_json

FORMAT_VERSION = 1


@runtime_checkable
class StreamScorer(Protocol):
    """Online scorer for one episode: fed one step at a time, returns that step's score."""

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        """Consume step t: positions (C, 2) pixels, valid (C,) bool. Returns score[t].

        Positions where ``valid`` is False are placeholders (the monitor passes the causal fill
        of :func:`~watchdog.core.episode.forward_fill`); the score must not depend on them.
        """
        ...


@runtime_checkable
class Detector(Protocol):
    """What the consumers of a detector call: the type they take.

    :func:`check_detector`, the calibration and evaluation pipeline
    (:mod:`watchdog.evaluation.pipeline`), the suite runner, :class:`~watchdog.online.OnlineMonitor`
    and the fusion's members are typed with this protocol, not with :class:`BaseDetector`
    (the implementation base of the built-in detectors): any class with these members runs
    through them, subclass or not.

    * ``fit`` / ``score`` / ``stream``: the contract of the module docstring (causal scores,
      a stream equal to ``score``);
    * ``can_attribute`` / ``entity_scores``: attribution, or :class:`NotAvailableError`;
    * ``clone`` / ``get_params`` / ``set_params``: refits (out-of-fold traces, same-seed
      determinism in :func:`check_detector`, the suite's model seed);
    * ``save`` / ``load``: the model directory round trip;
    * ``name`` and the fitted ``task_``, ``entity_names_``, ``image_size_`` (what it was fitted
      on): the evaluation records, the live monitor's scene check and template.

    The fitted attributes are protocol members, so a runtime ``isinstance(x, Detector)`` holds
    for a fitted detector only; the consumers rely on static typing, not on that check.
    """

    name: ClassVar[str]
    task_: str
    entity_names_: tuple[str, ...]
    image_size_: tuple[int, int]

    def fit(self, episodes: Sequence[Episode]) -> Self: ...

    def score(self, episode: Episode) -> np.ndarray: ...

    def stream(self, template: Episode) -> StreamScorer: ...

    def can_attribute(self) -> bool: ...

    def entity_scores(self, episode: Episode) -> np.ndarray: ...

    def clone(self) -> Self: ...

    def get_params(self) -> dict[str, Any]: ...

    def set_params(self, **params: Any) -> Self: ...

    def save(self, path: str | os.PathLike[str]) -> None: ...

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self: ...


def stream_entity_scores(stream: StreamScorer) -> np.ndarray | None:
    """The (C,) entity scores of the step ``stream`` consumed last, or None where it has none.

    None before the first update and for streams of detectors that do not attribute.
    """
    row = getattr(stream, "entity_scores_", None)
    return None if row is None else np.asarray(row, dtype=np.float64)


class _PrefixRescoreStream:
    """Fallback stream: rescores the growing prefix (exact, O(t) per step).

    ``entity_scores_`` rescores the prefix's attribution on demand (only when read).
    """

    def __init__(self, detector: Detector, template: Episode) -> None:
        self._det = detector
        self._tpl = template
        self._pos: list[np.ndarray] = []
        self._valid: list[np.ndarray] = []

    def _prefix(self) -> Episode:
        t = len(self._pos)
        return self._tpl.replace(
            positions=np.stack(self._pos),
            valid=np.stack(self._valid),
            labels=np.zeros(t, np.int8),
            failure="nominal",
            onset_step=None,
            world_positions=None,
            actions=None,
            proprio=None,
        )

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        self._pos.append(np.asarray(positions, dtype=np.float64))
        self._valid.append(np.asarray(valid, dtype=bool))
        return float(self._det.score(self._prefix())[-1])

    @property
    def entity_scores_(self) -> np.ndarray | None:
        if not self._pos or not self._det.can_attribute():
            return None
        return self._det.entity_scores(self._prefix())[-1]


class BaseDetector:
    """Shared plumbing: entity bookkeeping, fitted checks, params, save/load.

    Subclasses implement ``_fit(episodes)``, ``_score(episode) -> (T,)``, and
    ``_state() -> dict[str, np.ndarray]`` / ``_set_state(arrays)`` for persistence. Constructor
    arguments are plain hyperparameters, stored unchanged (scikit-learn contract); fitted
    attributes end in ``_``.
    """

    name: ClassVar[str] = "base"
    #: Whether the class implements ``_entity_scores`` (module docstring, "Attribution").
    supports_entity_scores: ClassVar[bool] = False
    #: Named hyperparameter sets for ``from_preset`` (``watchdog fit --preset``, ``name:preset``).
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}

    task_: str
    entity_names_: tuple[str, ...]
    image_size_: tuple[int, int]

    # ------------------------------------------------------------ params
    def get_params(self) -> dict[str, Any]:
        sig = inspect.signature(type(self).__init__)
        return {
            k: getattr(self, k)
            for k in sig.parameters
            if k != "self" and sig.parameters[k].kind is not inspect.Parameter.VAR_KEYWORD
        }

    def set_params(self, **params: Any) -> Self:
        """Set constructor parameters (scikit-learn style); unknown names raise ConfigError."""
        known = self.get_params()
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise ConfigError(f"{self.name}: unknown parameters {unknown}; known: {sorted(known)}")
        for k, v in params.items():
            setattr(self, k, v)
        return self

    @classmethod
    def from_preset(cls, preset: str, **params: Any) -> Self:
        """The detector with the hyperparameters of ``preset``, updated by ``params``."""
        if preset not in cls.PRESETS:
            known = ", ".join(cls.PRESETS) or "none"
            raise UnknownNameError(f"{cls.name}: unknown preset {preset!r}; known: {known}")
        return cls(**(cls.PRESETS[preset] | params))

    def clone(self) -> Self:
        """A fresh, unfitted detector with the same hyperparameters."""
        return type(self)(**self.get_params())

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # ------------------------------------------------------------ contract
    def fit(self, episodes: Sequence[Episode]) -> Self:
        episodes = list(episodes)
        task, names = check_same_entities(episodes, f"{self.name}.fit")
        self.task_, self.entity_names_ = task, names
        self.image_size_ = episodes[0].image_size
        self._fit(episodes)
        return self

    def score(self, episode: Episode) -> np.ndarray:
        self._check_episode(episode)
        out = np.asarray(self._score(episode), dtype=np.float64)
        if out.shape != (episode.T,):
            raise WatchdogError(
                f"{self.name}: score has shape {out.shape}, expected ({episode.T},)"
            )
        return out

    def can_attribute(self) -> bool:
        """Whether this detector offers :meth:`entity_scores` (per instance: a fusion
        attributes only when its members do)."""
        return type(self).supports_entity_scores

    def entity_scores(self, episode: Episode) -> np.ndarray:
        """(T, C) causal attribution: each entity's share of ``score`` (module docstring).

        Raises:
            NotAvailableError: The detector does not attribute its score to entities.
            NotFittedError, EntityMismatchError: As :meth:`score`.
        """
        if not self.can_attribute():
            raise NotAvailableError(
                f"detector {self.name!r} does not attribute its score to entities "
                "(no entity_scores; see its docstring)"
            )
        self._check_episode(episode)
        out = np.asarray(self._entity_scores(episode), dtype=np.float64)
        if out.shape != (episode.T, episode.C):
            raise WatchdogError(
                f"{self.name}: entity scores have shape {out.shape}, expected "
                f"({episode.T}, {episode.C})"
            )
        return out

    def stream(self, template: Episode) -> StreamScorer:
        """An online scorer whose outputs equal ``score`` on the same steps."""
        self._check_episode(template)
        return _PrefixRescoreStream(self, template)

    @property
    def is_fitted(self) -> bool:
        return hasattr(self, "task_")

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                f"detector {self.name!r} is not fitted: call fit() or load() first"
            )

    def _check_episode(self, episode: Episode) -> None:
        self._check_fitted()
        if episode.task != self.task_ or episode.entity_names != self.entity_names_:
            raise EntityMismatchError(
                f"episode {episode.episode_id!r} has task {episode.task!r} with entities "
                f"{list(episode.entity_names)}; detector {self.name!r} was fitted on "
                f"{self.task_!r} with {list(self.entity_names_)}"
            )

    # ------------------------------------------------------------ hooks
    def _fit(self, episodes: list[Episode]) -> None:
        raise NotImplementedError

    def _score(self, episode: Episode) -> np.ndarray:
        raise NotImplementedError

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        """(T, C) attribution; implemented where ``supports_entity_scores`` is True."""
        raise NotImplementedError

    def _state(self) -> dict[str, np.ndarray]:
        return {}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        pass

    # ------------------------------------------------------------ persistence
    def _header(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "format_version": FORMAT_VERSION,
            "task": self.task_,
            "entity_names": list(self.entity_names_),
            "image_size": list(self.image_size_),
            "params": self.get_params(),
        }

    def _write_payload(self, directory: Path) -> None:
        np.savez(directory / "arrays.npz", **self._state())  # type: ignore[arg-type]

    def _read_payload(self, directory: Path) -> None:
        path = directory / "arrays.npz"
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{path}: cannot read fitted arrays ({exc})") from None
        self._set_state(arrays)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted state to directory ``path`` atomically (temp dir, then rename)."""
        self._check_fitted()
        save_model_dir(Path(path), self._header(), self._write_payload)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        directory = Path(path)
        header = read_header(directory)
        if header["name"] != cls.name:
            raise DatasetError(f"{directory}: holds detector {header['name']!r}, not {cls.name!r}")
        where = f"{directory / 'detector.json'} params"
        det = cls(**validate(cls, header["params"], where, error=DatasetError))
        det.task_ = header["task"]
        det.entity_names_ = tuple(header["entity_names"])
        det.image_size_ = (int(header["image_size"][0]), int(header["image_size"][1]))
        det._read_payload(directory)
        return det


if TYPE_CHECKING:  # mypy checks that the implementation base implements the protocol

    def _implements_detector(detector: BaseDetector) -> Detector:
        return detector


def save_model_dir(
    path: Path, header: dict[str, Any], write_payload: Callable[[Path], None]
) -> None:
    """Atomically replace model directory ``path``: build it beside, then rename into place.

    A ``calibration.json`` already in ``path`` is dropped, since it belonged to the old fit.
    """
    with atomic_path(path, directory=True) as tmp:
        (tmp / "detector.json").write_text(json.dumps(header, indent=2, sort_keys=True))
        write_payload(tmp)


def read_header(directory: Path) -> dict[str, Any]:
    """Read and check ``detector.json`` of a saved model directory."""
    f = Path(directory) / "detector.json"
    if not f.is_file():
        raise DatasetError(f"{directory}: not a saved model (no detector.json)")
    header = validate(
        ModelHeader, read_json(f), str(f), what="field", allow_extra=True, error=DatasetError
    )
    if header["format_version"] != FORMAT_VERSION:
        raise DatasetError(
            f"{f}: format_version {header['format_version']} is not supported (expected {FORMAT_VERSION})"
        )
    return dict(header)


# ---------------------------------------------------------------------------- checker
def _other_task(ep: Episode) -> Episode:
    names = (*ep.entity_names[:-1], ep.entity_names[-1] + "_other")
    return ep.replace(task=ep.task + "_other", entity_names=names)


@dataclasses.dataclass(frozen=True)
class CheckReport:
    """What :func:`check_detector` ran: how many given episodes and built gap variants."""

    episodes: int
    gap_variants: int


def gap_variants(episodes: Sequence[Episode]) -> list[Episode]:
    """Three episodes with the gaps a live tracker produces, built from ``episodes``.

    One entity is unobserved over the first third (leading gap), one over the middle third
    (interior gap), one throughout (never seen); positions follow the one causal fill rule
    (:func:`~watchdog.core.episode.forward_fill`). The k-th variant comes from episode ``k % n`` and
    hides entity ``k % C``; the episode ids say which.
    """
    out = []
    for k, kind in enumerate(("leading", "interior", "never")):
        ep = episodes[k % len(episodes)]
        c, T = k % ep.C, ep.T
        lo, hi = {
            "leading": (0, max(1, T // 3)),
            "interior": (T // 3, max(T // 3 + 1, 2 * T // 3)),
        }.get(kind, (0, T))
        valid = ep.valid.copy()
        valid[lo:hi, c] = False
        out.append(
            ep.replace(
                valid=valid,
                positions=forward_fill(ep.positions, valid),
                episode_id=f"{ep.episode_id}+{kind}-gap-{ep.entity_names[c]}",
                meta={**ep.meta, "gap": [kind, ep.entity_names[c], lo, hi]},
            )
        )
    return out


def _scramble_invalid(ep: Episode, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(T, C, 2) positions of ``ep`` with every entry where ``valid`` is False drawn at random."""
    H, W = ep.image_size
    pos = ep.positions.copy()
    noise = rng.uniform(0, [W, H], size=pos.shape)
    return np.where(valid[..., None], pos, noise)


def check_detector(
    detector: Detector,
    episodes: Sequence[Episode],
    *,
    test_episodes: Sequence[Episode] | None = None,
    max_episodes: int | None = None,
    n_prefix: int = 4,
    tmp_dir: str | os.PathLike[str] | None = None,
    rtol: float = 1e-9,
    atol: float = 1e-9,
) -> CheckReport:
    """Check that an unfitted ``detector`` honours the Detector contract; raise CheckError if not.

    ``detector`` is any :class:`Detector` (a :class:`BaseDetector` subclass or not): the checks
    call the protocol's members only.

    Checks: scoring before fit raises :class:`NotFittedError`; ``fit`` returns self; scores are
    finite with shape (T,); two fits from the same hyperparameters (and so the same seed) give
    the same scores; prefix invariance ``score(ep.prefix(t))[-1] == score(ep)[t-1]``; the
    positions at invalid steps are not read (drawing them at random leaves every score
    unchanged: no placeholder is consumed); causality: scrambling the positions *and* the
    validity of steps >= t (the positions then re-filled by the one causal rule) leaves
    ``score[:t]`` unchanged; ``stream`` fed the random invalid positions reproduces ``score``;
    an episode of another task's entity list is refused; save/load round-trips the scores.
    For a detector that attributes (:meth:`BaseDetector.can_attribute`), the same checks run on
    ``entity_scores``: shape (T, C), finite, same-seed determinism, prefix invariance, no
    placeholder read, causality under the same scrambles, ``stream.entity_scores_`` equal to
    the batch rows at every step, and the save/load round trip; one that does not must raise
    :class:`NotAvailableError`.

    Every test episode is checked, plus :func:`gap_variants` of them (a leading gap, an
    interior gap, an entity never seen).

    Args:
        detector: An unfitted detector.
        episodes: Nominal episodes to fit on (all of them are used).
        test_episodes: Episodes to score (defaults to ``episodes``).
        max_episodes: Check only the first ``max_episodes`` test episodes (default all); the
            returned report says how many were checked.
        n_prefix: How many prefix lengths to test per episode.
        tmp_dir: Where to save the model for the round trip (a temp dir by default).
        rtol, atol: Tolerances for the equality checks (floating-point reassociation only).

    Returns:
        :class:`CheckReport` with the number of given test episodes checked and gap variants.
    """
    name = getattr(detector, "name", type(detector).__name__)
    given = list(test_episodes if test_episodes is not None else episodes)
    if max_episodes is not None:
        given = given[: max(1, int(max_episodes))]
    if not given:
        raise CheckError(f"{name}: no test episodes given")
    variants = gap_variants(given)
    tests = given + variants

    def close(a: np.ndarray, b: np.ndarray) -> bool:
        return bool(np.allclose(a, b, rtol=rtol, atol=atol))

    try:
        detector.clone().score(tests[0])
    except NotFittedError:
        pass
    except Exception as exc:
        raise CheckError(
            f"{name}: scoring before fit raised {type(exc).__name__}, not NotFittedError"
        ) from exc
    else:
        raise CheckError(f"{name}: scoring before fit did not raise")

    fitted = detector.fit(list(episodes))
    if fitted is not detector:
        raise CheckError(f"{name}: fit did not return self")
    twin = detector.clone().fit(list(episodes))
    rng = np.random.default_rng(0)
    for ep in tests:
        _check_episode(detector, twin, ep, rng, n_prefix, close, name)

    try:
        detector.score(_other_task(tests[0]))
    except EntityMismatchError:
        pass
    else:
        raise CheckError(f"{name}: an episode of another task's entity list was not refused")

    if not detector.can_attribute():
        try:
            detector.entity_scores(tests[0])
        except NotAvailableError:
            pass
        else:
            raise CheckError(
                f"{name}: does not attribute but entity_scores did not raise NotAvailableError"
            )

    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = Path(d) / "model"
        detector.save(path)
        loaded = type(detector).load(path)
        for ep in tests:
            if not close(loaded.score(ep), detector.score(ep)):
                raise CheckError(f"{name}: save/load changed the scores on {ep.episode_id!r}")
            if loaded.can_attribute() != detector.can_attribute():
                raise CheckError(f"{name}: save/load changed whether the detector attributes")
            if detector.can_attribute() and not close(
                loaded.entity_scores(ep), detector.entity_scores(ep)
            ):
                raise CheckError(
                    f"{name}: save/load changed the entity scores on {ep.episode_id!r}"
                )
    return CheckReport(episodes=len(given), gap_variants=len(variants))


def _check_episode(
    detector: Detector,
    twin: Detector,
    ep: Episode,
    rng: np.random.Generator,
    n_prefix: int,
    close: Callable[[np.ndarray, np.ndarray], bool],
    name: str,
) -> None:
    """The per-episode checks of :func:`check_detector`.

    For a detector that attributes, every check on the scores runs on the (T, C) entity scores
    too, on the same perturbed episodes (``ents`` below).
    """
    eid = ep.episode_id
    attributes = detector.can_attribute()

    def ents(e: Episode, what: str) -> np.ndarray:
        return _entity_trace(detector, e, name, what)

    s = detector.score(ep)
    if s.shape != (ep.T,):
        raise CheckError(f"{name}: score shape {s.shape} != ({ep.T},)")
    if not np.isfinite(s).all():
        raise CheckError(f"{name}: non-finite scores on episode {eid!r}")
    if not close(twin.score(ep), s):
        raise CheckError(f"{name}: two fits with the same seed give different scores on {eid!r}")
    E = ents(ep, eid) if attributes else None
    if E is not None and not close(_entity_trace(twin, ep, name, eid), E):
        raise CheckError(f"{name}: two fits with the same seed attribute {eid!r} differently")
    lengths = np.unique(np.r_[1, ep.T, rng.integers(1, ep.T + 1, size=max(0, n_prefix - 2))])
    for t in lengths:
        st = detector.score(ep.prefix(int(t)))
        if not close(st[-1:], s[t - 1 : t]) or not close(st, s[:t]):
            raise CheckError(
                f"{name}: prefix invariance broken on {eid!r} at t={t}: {st[-1]!r} != {s[t - 1]!r}"
            )
        if E is not None and not close(ents(ep.prefix(int(t)), eid), E[:t]):
            raise CheckError(f"{name}: entity scores not prefix invariant on {eid!r} at t={t}")
    # Placeholders: a position at an invalid step is a fill, not an observation.
    junk = _scramble_invalid(ep, ep.valid, rng)
    if (~ep.valid).any():
        if not close(detector.score(ep.replace(positions=junk)), s):
            raise CheckError(
                f"{name}: scores on {eid!r} changed when only positions at invalid steps changed "
                "(the detector reads fill placeholders; mask them with validity)"
            )
        if E is not None and not close(ents(ep.replace(positions=junk), eid), E):
            raise CheckError(
                f"{name}: entity scores on {eid!r} changed when only positions at invalid steps "
                "changed (they read fill placeholders)"
            )
    # Causality: scramble positions and validity from t on; score[:t] must not move. A gap
    # variant is cut where its gap ends, so a back-filled leading gap would show.
    gap = ep.meta.get("gap")
    t = int(rng.integers(1, ep.T)) if ep.T > 1 else 1
    if isinstance(gap, list) and 0 < int(gap[3]) < ep.T:
        t = int(gap[3])
    H, W = ep.image_size
    pos, valid = ep.positions.copy(), ep.valid.copy()
    pos[t:] = rng.uniform(0, [W, H], size=pos[t:].shape)
    valid[t:] = rng.random(valid[t:].shape) < 0.7
    scrambled = ep.replace(positions=forward_fill(pos, valid), valid=valid)
    s2 = detector.score(scrambled)
    if not close(s2[:t], s[:t]):
        raise CheckError(
            f"{name}: score[:{t}] on {eid!r} changed when the positions or validity of steps "
            f">= {t} changed (not causal)"
        )
    if E is not None and not close(ents(scrambled, eid)[:t], E[:t]):
        raise CheckError(
            f"{name}: entity scores [:{t}] on {eid!r} changed when the positions or validity of "
            f"steps >= {t} changed (not causal)"
        )
    stream = detector.stream(ep)
    online, rows = np.zeros(ep.T), []
    for k in range(ep.T):
        online[k] = stream.update(junk[k], ep.valid[k])
        if E is not None:
            rows.append(stream_entity_scores(stream))
    if not close(online, s):
        k = next(i for i in range(ep.T) if not close(online[i : i + 1], s[i : i + 1]))
        raise CheckError(
            f"{name}: stream differs from score on {eid!r} at step {k}: {online[k]!r} != {s[k]!r}"
        )
    if E is not None:
        for k, row in enumerate(rows):
            if row is None or row.shape != (ep.C,) or not close(row, E[k]):
                raise CheckError(
                    f"{name}: stream.entity_scores_ differs from entity_scores on {eid!r} at "
                    f"step {k}: {row!r} != {E[k]!r}"
                )


def _entity_trace(detector: Detector, ep: Episode, name: str, what: str) -> np.ndarray:
    """``detector.entity_scores(ep)``, checked for shape (T, C) and finiteness."""
    E = detector.entity_scores(ep)
    if E.shape != (ep.T, ep.C):
        raise CheckError(f"{name}: entity scores shape {E.shape} != ({ep.T}, {ep.C}) on {what!r}")
    if not np.isfinite(E).all():
        raise CheckError(f"{name}: non-finite entity scores on {what!r}")
    return E
