"""Parse and validate a VLM's JSON detection response (paper B.1 acceptance rule).

A response is accepted only if every expected object has a non-degenerate box inside
``[0, 1000]^2`` and non-empty fine and coarse labels. Objects are matched to the prompt's list by
order (the prompt asks to "keep objects in the correct order"); when the count differs, or the
labels name the expected objects in another order, they are matched by label instead.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from watchdog.core.errors import WatchdogError
from watchdog.perception.initialisers.prompts import COORD_RANGE, TaskPrompt


class ResponseError(WatchdogError, ValueError):
    """A VLM response is not a JSON object with an ``objects`` list."""


@dataclasses.dataclass(frozen=True)
class ParsedObject:
    """One accepted object.

    Attributes:
        fine_label, coarse_label: Non-empty labels.
        bbox: (4,) float64 (x1, y1, x2, y2) in [0, 1000]^2 normalised image coordinates.
        is_related: The response's ``is_related`` flag (None when absent).
    """

    fine_label: str
    coarse_label: str
    bbox: np.ndarray
    is_related: bool | None = None

    def pixel_box(self, image_size: tuple[int, int]) -> np.ndarray:
        """(4,) box in pixels of an (H, W) image."""
        H, W = image_size
        return self.bbox * np.array([W, H, W, H], dtype=np.float64) / COORD_RANGE


@dataclasses.dataclass(frozen=True)
class ParseResult:
    """Validation of one response against the N expected objects.

    Attributes:
        objects: N entries in prompt order: the accepted object, or None when missing/invalid.
        problems: N one-line reasons ("" for accepted objects).
        error: Whole-response problem (not JSON, no ``objects`` list), else None.
        notes: How objects were matched (``"order"``, ``"labels"``) and anything unusual.
    """

    objects: tuple[ParsedObject | None, ...]
    problems: tuple[str, ...]
    error: str | None = None
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Accepted: every expected object is valid."""
        return self.error is None and all(o is not None for o in self.objects)

    @property
    def n_valid(self) -> int:
        return sum(o is not None for o in self.objects)

    def summary(self) -> str:
        if self.error:
            return self.error
        bad = [f"#{i + 1}: {p}" for i, p in enumerate(self.problems) if p]
        return "ok" if not bad else "; ".join(bad)


_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.S | re.I)


def extract_json(text: str) -> Any:
    """The first JSON object (or array) in ``text``; code fences and chatter around it are skipped.

    Raises:
        ResponseError: nothing in ``text`` decodes as JSON.
    """
    if not isinstance(text, str):
        raise ResponseError(f"response is {type(text).__name__}, expected text")
    candidates = [m.group(1) for m in _FENCE.finditer(text)] + [text]
    dec = json.JSONDecoder()
    for cand in candidates:
        for start, ch in enumerate(cand):
            if ch not in "{[":
                continue
            try:
                obj, _ = dec.raw_decode(cand, start)
            except json.JSONDecodeError:
                continue
            if isinstance(obj, dict | list):
                return obj
    snippet = text.strip().replace("\n", " ")[:60]
    raise ResponseError(f"response holds no JSON object (starts {snippet!r})")


def _label(v: Any) -> str | None:
    return v.strip() if isinstance(v, str) and v.strip() else None


def validate_object(item: Any, min_size: float = 1.0) -> tuple[ParsedObject | None, str]:
    """Validate one response entry; returns (object or None, problem or "")."""
    if not isinstance(item, dict):
        return None, f"entry is {type(item).__name__}, expected an object"
    fine = _label(item.get("fine_label"))
    coarse = _label(item.get("coarse_label"))
    if fine is None:
        return None, "empty or missing fine_label"
    if coarse is None:
        return None, "empty or missing coarse_label"
    raw = item.get("bbox", item.get("bbox_2d"))
    if not isinstance(raw, list | tuple) or len(raw) != 4:
        return None, f"bbox must be a list of 4 numbers, got {raw!r}"[:120]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in raw):
        return None, f"bbox has non-numeric entries {raw!r}"[:120]
    box = np.array(raw, dtype=np.float64)
    if not all(math.isfinite(v) for v in box):
        return None, f"bbox has non-finite entries {box.tolist()}"
    if (box < 0).any() or (box > COORD_RANGE).any():
        return None, f"bbox {box.tolist()} is outside [0, {COORD_RANGE:g}]^2"
    if box[2] - box[0] < min_size or box[3] - box[1] < min_size:
        return None, f"bbox {box.tolist()} is degenerate (x2 <= x1 or y2 <= y1)"
    rel = item.get("is_related")
    return ParsedObject(fine, coarse, box, rel if isinstance(rel, bool) else None), ""


def _matches(item: Any, aliases: Sequence[str], keys: Sequence[str]) -> bool:
    if not isinstance(item, dict):
        return False
    text = " ".join(str(item.get(k, "")) for k in keys).lower()
    return any(a in text for a in aliases)


def parse_response(text: str, prompt: TaskPrompt, min_size: float = 1.0) -> ParseResult:
    """Parse ``text`` and validate it against ``prompt``'s expected objects.

    Args:
        text: The decoded model output.
        prompt: The task prompt (its ``objects`` give N and the label aliases).
        min_size: Smallest accepted box side, in [0, 1000] units.

    Returns:
        A :class:`ParseResult`; never raises on bad responses (they are reported in it).
    """
    N = prompt.n
    try:
        data = extract_json(text)
    except ResponseError as exc:
        return ParseResult((None,) * N, ("no JSON",) * N, error=str(exc))
    items = data.get("objects") if isinstance(data, dict) else data
    if not isinstance(items, list):
        return ParseResult(
            (None,) * N, ("no objects list",) * N, error="JSON has no 'objects' list"
        )
    assign: list[int | None] = list(range(N)) if len(items) == N else [None] * N
    how = "order"
    # label matching: used when the count differs or the labels name a different order
    by_label: list[int | None] = [None] * N
    used: set[int] = set()
    for keys in (("fine_label",), ("fine_label", "coarse_label")):  # fine labels first
        for i, obj in enumerate(prompt.objects):
            if by_label[i] is not None:
                continue
            for j, item in enumerate(items):
                if j not in used and _matches(item, obj.aliases, keys):
                    by_label[i] = j
                    used.add(j)
                    break
    if len(items) != N and any(j is not None for j in by_label):
        assign, how = by_label, "labels"
    elif len(items) == N and all(j is not None for j in by_label) and by_label != assign:
        assign, how = by_label, "labels"
    elif len(items) != N:
        assign = [i if i < len(items) else None for i in range(N)]
    notes = [f"matched by {how}"]
    if len(items) != N:
        notes.append(f"{len(items)} objects returned, {N} expected")
    objects: list[ParsedObject | None] = []
    problems: list[str] = []
    for slot in assign:
        if slot is None:
            objects.append(None)
            problems.append("missing")
            continue
        o, why = validate_object(items[slot], min_size)
        objects.append(o)
        problems.append(why)
    return ParseResult(tuple(objects), tuple(problems), None, tuple(notes))
