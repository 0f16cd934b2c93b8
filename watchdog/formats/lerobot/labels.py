"""Failure labels of a LeRobot episode, from the first source found.

In order: a BotFails per-episode label CSV, a per-frame 0/1 label column
(:data:`~.layout.LABEL_COLUMNS`), the episode's onset field, its failure name, its anomaly
flag, its success flag (or a ``next.success`` column). An episode-level failure without an
onset labels every step 1; ``notes["label_source"]`` says which source was used.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import NOMINAL
from watchdog.core.errors import DatasetError
from watchdog.formats import botfails
from watchdog.formats._common import failure_name, labels_from_steps, onset_labels
from watchdog.formats.lerobot.columns import as_bool, field
from watchdog.formats.lerobot.layout import LABEL_COLUMNS, NEXT_SUCCESS

# Per-episode fields of foreign datasets that carry failure labels, in the order looked for.
FAILURE_FIELDS = ("failure", "failure_mode", "failure_type", "anomaly_type")
ONSET_FIELDS = ("onset_step", "failure_onset", "anomaly_onset", "failure_onset_step")
SUCCESS_FIELDS = ("success", "is_success", "episode_success")
ANOMALY_FIELDS = ("is_anomaly", "anomaly", "is_failure", "failed")

#: (labels (T,), onset_step, failure name, notes)
Labels = tuple[np.ndarray, int | None, str, dict[str, Any]]

_WHOLE = "episode-level label without onset: every step labelled 1"


def episode_labels(
    row: Mapping[str, Any],
    frames: Mapping[str, np.ndarray],
    labels_dir: Path | None,
    data_file: Path,
    root: Path,
) -> Labels:
    """(labels, onset_step, failure, notes) of one episode from the first source found.

    Args:
        row: The episode's metadata row.
        frames: Its per-frame columns.
        labels_dir: The BotFails label CSV folder of its dataset, if any.
        data_file: The data file its frames came from (named in errors).
        root: The dataset directory (named in errors).
    """
    idx = int(row["episode_index"])
    T = int(row["length"])
    notes: dict[str, Any] = {}
    raw = _step_labels(idx, T, frames, labels_dir, data_file, notes)
    onset_field = field(row, ONSET_FIELDS)
    onset_given: int | None = None
    if onset_field is not None:
        onset_given = int(onset_field)
        onset_given = None if onset_given < 0 else onset_given
    fname = field(row, FAILURE_FIELDS)
    where = f"{root}: episode {idx}"
    if raw is not None:
        return _from_steps(raw, onset_field is not None, onset_given, fname, where, notes)
    if onset_field is not None:
        return _from_onset(T, onset_given, fname, where, notes)
    return _from_episode_flags(row, frames, T, fname, notes)


def _step_labels(
    idx: int,
    T: int,
    frames: Mapping[str, np.ndarray],
    labels_dir: Path | None,
    data_file: Path,
    notes: dict[str, Any],
) -> np.ndarray | None:
    """Per-step labels (T,) from a BotFails label CSV or a label column, or None; notes the
    source."""
    if labels_dir is not None:
        csv = botfails.label_csv_path(labels_dir, idx)
        if csv.is_file():
            notes["label_source"] = f"csv:{csv}"
            return botfails.read_label_csv(csv, T, idx)
        if any(labels_dir.glob("episode_*_labels.csv")):
            raise DatasetError(f"{csv}: missing label file for episode {idx}")
    col = next((c for c in LABEL_COLUMNS if c in frames), None)
    if col is None:
        return None
    raw = frames[col]
    notes["label_source"] = f"column:{col}"
    if raw.ndim == 2 and raw.shape[1] == 1:
        raw = raw[:, 0]
    if raw.dtype.kind == "f" and np.isnan(raw).any():
        raise DatasetError(f"{data_file}: episode {idx}: {col!r} has NaN")
    return raw


def _from_steps(
    raw: np.ndarray,
    has_onset_field: bool,
    onset_given: int | None,
    fname: Any,
    where: str,
    notes: dict[str, Any],
) -> Labels:
    """Labels from per-step values (normalised to one 0 -> 1 switch); an onset field, if the
    episode has one, must agree with them."""
    labels, onset, changed = labels_from_steps(raw, where + f" ({notes['label_source']})")
    if changed:
        notes["labels_normalised_steps"] = changed
    if has_onset_field and onset_given != onset:
        raise DatasetError(
            f"{where}: step labels start at {onset}, the episode field says onset_step "
            f"{onset_given}"
        )
    if onset is None:
        return labels, None, NOMINAL, notes
    return labels, onset, failure_name(fname, "anomaly"), notes


def _from_onset(
    T: int, onset_given: int | None, fname: Any, where: str, notes: dict[str, Any]
) -> Labels:
    """Labels from the episode's onset field (negative: nominal)."""
    if onset_given is not None and not 0 <= onset_given < T:
        raise DatasetError(f"{where}: onset_step {onset_given} is outside [0, {T})")
    notes["label_source"] = "episode:onset_step"
    return (
        onset_labels(T, onset_given),
        onset_given,
        NOMINAL if onset_given is None else failure_name(fname, "failure"),
        notes,
    )


def _from_episode_flags(
    row: Mapping[str, Any],
    frames: Mapping[str, np.ndarray],
    T: int,
    fname: Any,
    notes: dict[str, Any],
) -> Labels:
    """Labels from an episode-level failure name, anomaly flag or success flag (a failed
    episode is labelled 1 from step 0); none of them: nominal, ``label_source`` none."""
    if isinstance(fname, str) and fname and fname != NOMINAL:
        notes.update(label_source="episode:failure", label_note=_WHOLE)
        return onset_labels(T, 0), 0, fname, notes
    anomaly = as_bool(field(row, ANOMALY_FIELDS))
    if anomaly is not None:
        notes["label_source"] = "episode:anomaly"
        if anomaly:
            notes["label_note"] = _WHOLE
            return onset_labels(T, 0), 0, "anomaly", notes
        return onset_labels(T, None), None, NOMINAL, notes
    success = as_bool(field(row, SUCCESS_FIELDS))
    if success is None and NEXT_SUCCESS in frames:
        success = bool(np.asarray(frames[NEXT_SUCCESS]).astype(bool).any())
        notes["label_source"] = f"column:{NEXT_SUCCESS}"
    elif success is not None:
        notes["label_source"] = "episode:success"
    if success is False:
        notes["label_note"] = _WHOLE
        return onset_labels(T, 0), 0, "failure", notes
    if success is None:
        notes["label_source"] = "none"
    return onset_labels(T, None), None, NOMINAL, notes
