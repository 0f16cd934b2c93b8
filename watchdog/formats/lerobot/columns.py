"""Reading columns and features: parquet columns as numpy, entity names, image size, and the
per-episode fields of foreign datasets."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError
from watchdog.formats.lerobot.layout import NS, TRACKS, TRACKS_VALID, arrow


def to_numpy(col: Any, name: str, where: object) -> np.ndarray:
    """A pyarrow column -> (N,) for scalars or (N, D) for list columns; nulls -> NaN (floats)."""
    pa, _ = arrow()
    arr = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        n = len(arr)
        if arr.null_count:
            raise DatasetError(f"{where}: column {name!r} has {arr.null_count} null rows")
        if pa.types.is_fixed_size_list(t):
            width = t.list_size
        else:
            lengths = np.asarray(arr.value_lengths().to_numpy(zero_copy_only=False))
            if n and (lengths != lengths[0]).any():
                raise DatasetError(f"{where}: column {name!r} has rows of different lengths")
            width = int(lengths[0]) if n else 0
        flat = arr.flatten()
        if pa.types.is_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
            raise DatasetError(f"{where}: column {name!r} is nested deeper than one list level")
        values = np.asarray(flat.to_numpy(zero_copy_only=False))
        return values.reshape(n, width)
    return np.asarray(arr.to_numpy(zero_copy_only=False))


def feature_names(features: Mapping[str, Any], key: str) -> list[str] | None:
    """``features[key]["names"]`` as strings (a ``{"motors": [...]}`` style entry unwrapped)."""
    names = features.get(key, {}).get("names")
    if isinstance(names, dict):  # {"motors": [...]} style
        names = next(iter(names.values()), None)
    return [str(n) for n in names] if isinstance(names, list) else None


def entity_names(features: Mapping[str, Any], C: int) -> tuple[str, ...]:
    """Entity names from the features' ``names`` (``a.x, a.y, ...`` or ``a, b, ...``)."""
    tn = feature_names(features, TRACKS)
    if tn is not None and len(tn) == 2 * C:
        base = [re.sub(r"[._](x|y|u|v|col|row)$", "", n) for n in tn]
        if base[0::2] == base[1::2]:
            return tuple(base[0::2])
    if tn is not None and len(tn) == C:
        return tuple(tn)
    vn = feature_names(features, TRACKS_VALID)
    if vn is not None and len(vn) == C:
        return tuple(vn)
    return tuple(f"entity_{c}" for c in range(C))


def image_size(features: Mapping[str, Any]) -> tuple[int, int] | None:
    """(H, W) the tracks refer to: the tracks' ``info.image_size``, else the first image or
    video feature's shape."""
    info = features.get(TRACKS, {}).get("info") or {}
    if isinstance(info, dict) and isinstance(info.get("image_size"), list | tuple):
        h, w = info["image_size"]
        return int(h), int(w)
    for ft in features.values():
        if isinstance(ft, dict) and ft.get("dtype") in ("video", "image"):
            shape = list(ft.get("shape", []))
            names = ft.get("names") or []
            if len(shape) == 3:
                if names and str(names[0]).startswith("channel"):
                    return int(shape[1]), int(shape[2])
                return int(shape[0]), int(shape[1])
    return None


def field(row: Mapping[str, Any], names: Sequence[str]) -> Any:
    """The first of the per-episode fields ``names`` (this project's ``watchdog/<name>`` before
    the plain name) that is set."""
    for n in names:
        for key in (NS + n, n):
            v = row.get(key)
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                return v
    return None


def as_bool(v: Any) -> bool | None:
    """A flag field (bool, number or a word such as ``"success"``) as a bool; None: not one."""
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | float | np.integer | np.floating):
        return bool(v)
    if isinstance(v, str):
        t = v.strip().lower()
        if t in ("true", "1", "yes", "success", "succeeded"):
            return True
        if t in ("false", "0", "no", "failure", "failed", "fail"):
            return False
    return None
