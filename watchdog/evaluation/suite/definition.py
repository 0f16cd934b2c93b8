"""Suite definitions (committed JSON) and their pinned dataset digests.

A suite file ``watchdog/evaluation/suite/suites/NAME.json`` (or any path given to :func:`load_suite`)::

    {
      "schema": "robot-watchdog/suite", "schema_version": 1,
      "name": "v1-ci", "description": "...",
      "alpha": 0.1, "band": "max", "persist": 1,
      "model_seed": 0,
      "bootstrap": {"B": 1000, "seed": 0, "level": 0.95},
      "detectors": ["tpc", "ae-recon:cpu"],
      "tasks": [
        {"task": "table_setting", "embodiment": "mocap-gripper", "seed": 0,
         "train": 30, "calib": 20, "test_per_mode": 4,
         "failures": null, "benign": null, "video": false}
      ]
    }

``failures`` / ``benign`` of ``null`` mean every mode the task defines; a suite that must not
change when a mode is added lists them. ``band`` is the calibration band of
:class:`~watchdog.calibration.conformal.ConformalCalibrator` (``"max"``: the paper's flat threshold,
B.4.2) and ``persist`` its persistence rule (1: the paper's single-step alarm).

Beside the suite, ``NAME.digests.json`` holds ``{"suite", "definition_sha256", "tasks": {task:
{split: {episode_id: sha256}}}}``: the content digest (:meth:`watchdog.core.episode.Episode.digest`) of
every episode the suite generates, written by ``watchdog suite digests NAME``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError, UnknownNameError
from watchdog.evaluation.suite.bootstrap import BootstrapSpec
from watchdog.io.atomic import atomic_write_json
from watchdog.io.dataset import SPLITS

SUITE_SCHEMA = "robot-watchdog/suite"
DIGESTS_SCHEMA = "robot-watchdog/suite-digests"
SUITES_DIR = Path(__file__).parent / "suites"
#: The embodiments the simulator provides: one mocap-driven parallel gripper for both tasks.
EMBODIMENTS = ("mocap-gripper",)
BANDS = ("max",)  # "progress" needs out-of-fold reference traces; not pinned by a suite yet


class DigestMismatchError(DatasetError):
    """Generated data differs from the suite's committed digests (one line: split, episode)."""


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task of a suite: what ``generate_dataset`` is called with."""

    task: str
    embodiment: str
    seed: int
    train: int
    calib: int
    test_per_mode: int
    failures: tuple[str, ...] | None = None
    benign: tuple[str, ...] | None = None
    video: bool = False

    def generate_kwargs(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "seed": self.seed,
            "n_train": self.train,
            "n_calib": self.calib,
            "n_test_per_mode": self.test_per_mode,
            "failures": None if self.failures is None else list(self.failures),
            "benign": None if self.benign is None else list(self.benign),
            "video": self.video,
        }


@dataclasses.dataclass(frozen=True)
class Suite:
    """A parsed suite definition (module docstring); ``path`` is the file it came from."""

    name: str
    description: str
    alpha: float
    band: str
    persist: int
    model_seed: int | None
    bootstrap: BootstrapSpec
    detectors: tuple[str, ...]
    tasks: tuple[TaskSpec, ...]
    path: Path
    raw: Mapping[str, Any]

    @property
    def digests_path(self) -> Path:
        return self.path.with_name(f"{self.name}.digests.json")

    @property
    def sha256(self) -> str:
        """Digest of the definition's canonical JSON (what the digests file was written for)."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True).encode()).hexdigest()

    def task(self, name: str) -> TaskSpec:
        for t in self.tasks:
            if t.task == name:
                return t
        raise UnknownNameError(f"suite {self.name}: no task {name!r}")


def list_suites() -> list[Suite]:
    """The suites shipped in the package, by name."""
    return [load_suite(p) for p in sorted(SUITES_DIR.glob("*.json")) if _is_suite(p)]


def _is_suite(p: Path) -> bool:
    return not p.name.endswith(".digests.json")


def load_suite(name_or_path: str | os.PathLike[str]) -> Suite:
    """A shipped suite by name (``v1``, ``v1-ci``) or a suite file by path.

    Raises:
        UnknownNameError: Neither a shipped suite nor a file.
        ConfigError: The file is not a valid suite (one line naming the file and the key).
    """
    p = Path(name_or_path)
    if not p.is_file():
        p = SUITES_DIR / f"{name_or_path}.json"
    if not p.is_file() or not _is_suite(p):
        known = ", ".join(s.name for s in list_suites())
        raise UnknownNameError(f"unknown suite {str(name_or_path)!r}; known: {known}")
    try:
        raw = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{p}: not a JSON suite file ({exc})") from None
    return _parse(raw, p)


def _need(d: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in d:
        raise ConfigError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, kind):  # bool is an int; never a count here
        raise ConfigError(f"{where}: {key!r} has the wrong type: {v!r}")
    return v


def _names(v: Any, where: str, key: str) -> tuple[str, ...] | None:
    if v is None:
        return None
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{where}: {key!r} must be null or a list of names, got {v!r}")
    return tuple(v)


def _parse(raw: Any, path: Path) -> Suite:
    where = str(path)
    if not isinstance(raw, dict) or raw.get("schema") != SUITE_SCHEMA:
        raise ConfigError(f"{where}: not a suite file (schema must be {SUITE_SCHEMA!r})")
    name = _need(raw, "name", str, where)
    alpha = float(_need(raw, "alpha", (int, float), where))
    if not 0 < alpha < 1:
        raise ConfigError(f"{where}: 'alpha' must be in (0, 1), got {alpha}")
    band = raw.get("band", "max")
    if band not in BANDS:
        raise ConfigError(f"{where}: 'band' {band!r}: a suite supports {', '.join(BANDS)}")
    persist = raw.get("persist", 1)
    if isinstance(persist, bool) or not isinstance(persist, int) or persist < 1:
        raise ConfigError(f"{where}: 'persist' must be an integer >= 1, got {persist!r}")
    model_seed = raw.get("model_seed")
    if model_seed is not None and (isinstance(model_seed, bool) or not isinstance(model_seed, int)):
        raise ConfigError(f"{where}: 'model_seed' must be null or an integer, got {model_seed!r}")
    b = raw.get("bootstrap", {})
    if not isinstance(b, dict):
        raise ConfigError(f"{where}: 'bootstrap' must be an object, got {b!r}")
    try:
        boot = BootstrapSpec(**b)
    except TypeError as exc:
        raise ConfigError(f"{where}: 'bootstrap': {exc}") from None
    dets = _names(_need(raw, "detectors", list, where), where, "detectors") or ()
    if not dets:
        raise ConfigError(f"{where}: 'detectors' is empty")
    tasks_raw = _need(raw, "tasks", list, where)
    tasks = tuple(_parse_task(t, f"{where} tasks[{i}]") for i, t in enumerate(tasks_raw))
    if not tasks or len({t.task for t in tasks}) != len(tasks):
        raise ConfigError(f"{where}: 'tasks' must list each task once, at least one")
    return Suite(
        name=name,
        description=str(raw.get("description", "")),
        alpha=alpha,
        band=band,
        persist=persist,
        model_seed=model_seed,
        bootstrap=boot.checked(where),
        detectors=dets,
        tasks=tasks,
        path=path.resolve(),
        raw=raw,
    )


def _parse_task(t: Any, where: str) -> TaskSpec:
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: must be an object, got {t!r}")
    emb = t.get("embodiment", EMBODIMENTS[0])
    if emb not in EMBODIMENTS:
        raise ConfigError(f"{where}: unknown embodiment {emb!r}; known: {', '.join(EMBODIMENTS)}")
    counts = {}
    for key in ("seed", "train", "calib", "test_per_mode"):
        v = _need(t, key, int, where)
        if v < (1 if key != "seed" else 0):
            raise ConfigError(f"{where}: {key!r} must be >= {1 if key != 'seed' else 0}, got {v}")
        counts[key] = v
    return TaskSpec(
        task=_need(t, "task", str, where),
        embodiment=emb,
        failures=_names(t.get("failures"), where, "failures"),
        benign=_names(t.get("benign"), where, "benign"),
        video=bool(t.get("video", False)),
        **counts,
    )


# ----------------------------------------------------------------------------- digests
def read_digests(suite: Suite) -> dict[str, dict[str, dict[str, str]]]:
    """The committed ``{task: {split: {episode_id: sha256}}}`` of ``suite``.

    Raises:
        DatasetError: No digests file, or one written for another definition of the suite.
    """
    f = suite.digests_path
    if not f.is_file():
        raise DatasetError(
            f"suite {suite.name}: no digests file {f}; write it with "
            f"'watchdog suite digests {suite.name}'"
        )
    try:
        d = json.loads(f.read_text())
        tasks = d["tasks"]
        sha = d["definition_sha256"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{f}: not a suite digests file ({exc})") from None
    if sha != suite.sha256:
        raise DatasetError(
            f"{f}: written for another definition of suite {suite.name} (definition sha256 "
            f"{sha[:12]} != {suite.sha256[:12]}); rewrite it with 'watchdog suite digests "
            f"{suite.name}'"
        )
    return tasks


def digests_of(episodes: Sequence[Episode]) -> dict[str, str]:
    """``{episode_id: sha256}`` computed from the episodes' content (not from a manifest)."""
    return {ep.episode_id: ep.digest() for ep in episodes}


def _cpu_hint() -> str:
    """The likely cause when the code is unchanged: the digests are the AVX2 kernel paths'
    (OpenBLAS and numpy choose AVX-512 code at run time on CPUs that have it; scripts/setup.sh)."""
    if os.environ.get("OPENBLAS_CORETYPE") and os.environ.get("NPY_DISABLE_CPU_FEATURES"):
        return ""
    return (
        " (if the code is unchanged: generate with the CPU settings scripts/setup.sh exports, "
        "OPENBLAS_CORETYPE=Haswell and NPY_DISABLE_CPU_FEATURES, README 'Benchmark suites')"
    )


def check_split(
    suite: Suite, task: str, split: str, episodes: Sequence[Episode], pinned: Mapping[str, str]
) -> None:
    """Refuse episodes whose content differs from the committed digests.

    Raises:
        DigestMismatchError: One line naming the suite, the task, the split and the first
            episode (id and index) that is missing, extra or differs.
    """
    where = f"suite {suite.name}: {task} {split} split"
    got = [(ep.episode_id, ep.digest()) for ep in episodes]
    want = list(pinned.items())
    for i, ((gid, gsha), (wid, wsha)) in enumerate(zip(got, want, strict=False)):
        if gid != wid:
            raise DigestMismatchError(
                f"{where}: episode {i} is {gid!r}, the committed digests list {wid!r} "
                f"({suite.digests_path.name}); refusing to score data that differs"
            )
        if gsha != wsha:
            raise DigestMismatchError(
                f"{where}: episode {gid!r} (index {i}) has sha256 {gsha[:12]}, committed "
                f"{wsha[:12]} ({suite.digests_path.name}); refusing to score data that differs"
                f"{_cpu_hint()}"
            )
    if len(got) != len(want):
        first = (got if len(got) > len(want) else want)[min(len(got), len(want))][0]
        raise DigestMismatchError(
            f"{where}: {len(got)} episodes, the committed digests list {len(want)} (first "
            f"unmatched: {first!r}); refusing to score data that differs"
        )


def save_digests(suite: Suite, tasks: Mapping[str, Mapping[str, Mapping[str, str]]]) -> Path:
    """Write ``NAME.digests.json`` beside the suite file (atomic); returns its path."""
    for t, splits in tasks.items():
        missing = [s for s in SPLITS if s not in splits]
        if missing:
            raise ConfigError(f"suite {suite.name}: task {t} lacks splits {missing}")
    atomic_write_json(
        suite.digests_path,
        {
            "schema": DIGESTS_SCHEMA,
            "suite": suite.name,
            "definition_sha256": suite.sha256,
            "tasks": {t: {s: dict(tasks[t][s]) for s in SPLITS} for t in tasks},
        },
    )
    return suite.digests_path
