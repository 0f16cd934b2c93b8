"""Markdown tables of evaluate records, in the shape of the paper's Fig. 4/9."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

COLUMNS = (
    ("AUPR", "step", "aupr"),
    ("max-MCC", "step", "max_mcc"),
    ("TPR", "step", "tpr"),
    ("TNR", "step", "tnr"),
    ("MCC", "step", "mcc"),
    ("det. rate", "episode", "detection_rate"),
    ("FAR", "episode", "false_alarm_rate"),
    ("delay s", "episode", "median_delay_s"),
)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if v != v else f"{v:.3f}"
    return str(v)


def _row(label: str, block: dict[str, Any]) -> str:
    return "| " + " | ".join([label, *(_fmt(block[g].get(k)) for _, g, k in COLUMNS)]) + " |"


def _header(first: str) -> list[str]:
    names = [first, *(c[0] for c in COLUMNS)]
    return ["| " + " | ".join(names) + " |", "|" + "|".join("---" for _ in names) + "|"]


def overall_table(records: Sequence[dict[str, Any]]) -> str:
    """One row per detector, pooled over every test episode."""
    return "\n".join([*_header("detector"), *(_row(r["detector"], r) for r in records)])


def per_mode_table(records: Sequence[dict[str, Any]]) -> str:
    """One row per (failure mode or benign variation, detector)."""
    lines = _header("mode / detector")
    modes = sorted({m for r in records for m in r.get("per_failure", {})})
    for m in modes:
        for r in records:
            if m in r["per_failure"]:
                lines.append(_row(f"{m} / {r['detector']}", r["per_failure"][m]))
    benign = sorted({b for r in records for b in r.get("per_benign", {})})
    for b in benign:
        for r in records:
            if b in r.get("per_benign", {}):
                lines.append(_row(f"benign:{b} / {r['detector']}", r["per_benign"][b]))
    return "\n".join(lines)
