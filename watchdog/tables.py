"""Markdown tables of evaluate records, in the shape of the paper's Fig. 4/9.

Every table, the CSV of ``watchdog benchmark`` and the legend under the tables are built from
one list of column specs, :data:`COLUMNS`; a new column is one more :class:`Column` there (or a
``columns=`` argument), never a copy of the table code. The episode-level definitions are those
of :mod:`watchdog.metrics`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple


class Column(NamedTuple):
    """One table column: header label, record block (``"step"``/``"episode"``), key, meaning."""

    label: str
    group: str
    key: str
    description: str


COLUMNS: tuple[Column, ...] = (
    Column("AUPR", "step", "aupr", "step-level average precision of the scores"),
    Column("max-MCC", "step", "max_mcc", "step-level MCC at the best threshold"),
    Column("TPR", "step", "tpr", "step-level true-positive rate at the conformal threshold"),
    Column("TNR", "step", "tnr", "step-level true-negative rate at the conformal threshold"),
    Column("MCC", "step", "mcc", "step-level MCC at the conformal threshold"),
    Column(
        "det.",
        "episode",
        "detection_rate",
        "failure episodes whose first alarm is at or after the onset",
    ),
    Column(
        "early",
        "episode",
        "early_alarm_rate",
        "failure episodes whose first alarm precedes the onset (a false alarm, not a detection)",
    ),
    Column(
        "FAR",
        "episode",
        "false_alarm_rate",
        "false alarms (nominal, benign, early-alarmed failure episodes) / episodes with a step "
        "before any failure",
    ),
    Column(
        "FAR nom.",
        "episode",
        "nominal_false_alarm_rate",
        "plain nominal episodes with any alarm (the rate α bounds)",
    ),
    Column(
        "FAR benign",
        "episode",
        "benign_false_alarm_rate",
        "benign-variation episodes with any alarm",
    ),
    Column("delay s", "episode", "median_delay_s", "median delay of the detected episodes"),
    Column(
        "loc. n",
        "localisation",
        "n",
        "detected failure episodes with affected entities, ranked at their first alarm",
    ),
    Column(
        "loc. top-1",
        "localisation",
        "top1",
        "detected failure episodes whose top entity at the first alarm is an affected one "
        "(end effector unranked; watchdog/localisation.py)",
    ),
    Column(
        "loc. top-2",
        "localisation",
        "top2",
        "detected failure episodes whose top two entities hold min(2, |affected|) affected ones",
    ),
    Column(
        "localised",
        "localisation",
        "localised",
        "top-1 for one affected entity, top-2 for two (swap, order violation)",
    ),
)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if v != v else f"{v:.3f}"
    return str(v)


def cell(block: dict[str, Any], column: Column) -> Any:
    """The value of ``column`` in a record or per-mode block; None where it has none.

    A group that is missing or null (a detector that does not attribute has no localisation)
    gives None; a group that pools its values under ``"overall"`` (a record's localisation
    block) is read there.
    """
    group = block.get(column.group) or {}
    if column.key not in group and isinstance(group.get("overall"), dict):
        group = group["overall"]
    return group.get(column.key)


def _row(label: str, block: dict[str, Any], columns: Sequence[Column]) -> str:
    cells = (_fmt(cell(block, c)) for c in columns)
    return "| " + " | ".join([label, *cells]) + " |"


def _header(first: str, columns: Sequence[Column]) -> list[str]:
    names = [first, *(c.label for c in columns)]
    return ["| " + " | ".join(names) + " |", "|" + "|".join("---" for _ in names) + "|"]


def _detector(record: dict[str, Any]) -> str:
    return str(record["detector"])


def overall_table(
    records: Sequence[dict[str, Any]],
    columns: Sequence[Column] = COLUMNS,
    label: Callable[[dict[str, Any]], str] = _detector,
) -> str:
    """One row per record (detector), pooled over every test episode."""
    rows = [_row(label(r), r, columns) for r in records]
    return "\n".join([*_header("detector", columns), *rows])


def per_mode_table(
    records: Sequence[dict[str, Any]],
    columns: Sequence[Column] = COLUMNS,
    label: Callable[[dict[str, Any]], str] = _detector,
) -> str:
    """One row per (failure mode or benign variation, record)."""
    lines = _header("mode / detector", columns)
    for key, prefix in (("per_failure", ""), ("per_benign", "benign:")):
        names = sorted({m for r in records for m in r.get(key, {})})
        for m in names:
            for r in records:
                if m in r.get(key, {}):
                    lines.append(_row(f"{prefix}{m} / {label(r)}", r[key][m], columns))
    return "\n".join(lines)


def legend(columns: Sequence[Column] = COLUMNS) -> str:
    """A Markdown bullet list: each column label and what it measures."""
    return "\n".join(f"- **{c.label}**: {c.description}" for c in columns)
