"""Markdown tables of evaluate records, in the shape of the paper's Fig. 4/9.

Every table, the CSV of ``watchdog benchmark`` and the legend under the tables are built from
one list of column specs, :data:`COLUMNS`; a new column is one more :class:`Column` there (or a
``columns=`` argument), never a copy of the table code. The episode-level definitions are those
of :mod:`watchdog.evaluation.metrics`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from watchdog.evaluation.localisation import localisation_table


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
        "(end effector unranked; watchdog/evaluation/localisation.py)",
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


def point_label(record: dict[str, Any]) -> str:
    """``detector`` for the paper's rule (band max, k = 1), else ``detector [band, k=K]``.

    ``k=K`` means K consecutive steps above the band, ``K/N`` K of the last N.
    """
    band, k = record.get("band", "max"), int(record.get("persist", 1))
    n = int(record.get("persist_window") or k)
    if band == "max" and k == 1:
        return _detector(record)
    rule = f"k={k}" if n == k else f"{k}/{n}"
    return f"{_detector(record)} [{band}, {rule}]"


#: Columns of :func:`operating_table` after the per-mode detection rates.
OPERATING_COLUMNS: tuple[Column, ...] = tuple(
    c
    for c in COLUMNS
    if c.key in ("detection_rate", "early_alarm_rate", "nominal_false_alarm_rate")
)
_DELAY = next(c for c in COLUMNS if c.key == "median_delay_s")


def operating_table(records: Sequence[dict[str, Any]]) -> str:
    """One row per detector and operating point (band, persistence): the episode detection
    rate overall and per failure mode, the early-alarm and nominal false-alarm rates, the
    false-alarm rate of each benign variation, and the median delay (issue 16's goal table).

    The per-mode cells are the ``det.`` column of each ``per_failure`` block and the per-benign
    cells the ``FAR benign`` column of each ``per_benign`` block, so their meaning is that of
    :data:`COLUMNS`.
    """
    det = next(c for c in COLUMNS if c.key == "detection_rate")
    far_b = next(c for c in COLUMNS if c.key == "benign_false_alarm_rate")
    modes = sorted({m for r in records for m in r.get("per_failure", {})})
    benign = sorted({b for r in records for b in r.get("per_benign", {}) if b != "none"})
    names = [
        "detector",
        "band",
        "k",
        *(c.label for c in OPERATING_COLUMNS),
        *(f"{det.label} {m}" for m in modes),
        *(f"FAR {b}" for b in benign),
        _DELAY.label,
    ]
    lines = ["| " + " | ".join(names) + " |", "|" + "|".join("---" for _ in names) + "|"]
    for r in records:
        k, n = int(r.get("persist", 1)), int(r.get("persist_window") or r.get("persist", 1))
        cells = [_detector(r), str(r.get("band", "max")), str(k) if n == k else f"{k}/{n}"]
        cells += [_fmt(cell(r, c)) for c in OPERATING_COLUMNS]
        cells += [_fmt(cell(r.get("per_failure", {}).get(m, {}), det)) for m in modes]
        cells += [_fmt(cell(r.get("per_benign", {}).get(b, {}), far_b)) for b in benign]
        cells.append(_fmt(cell(r, _DELAY)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def benchmark_sections(results: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``(heading, Markdown table)`` of each table of a benchmark, from its ``results.json``.

    The tables of ``results.md`` (its ``##`` sections, in order); the HTML report renders the
    same sections from the same records. The headings name the operating point of the
    per-detector tables: the first band and persistence of the run.
    """
    bands, persist = results.get("bands") or ["max"], results.get("persist") or [1]
    k0, window = int(persist[0]), results.get("persist_window")
    primary = f"band {bands[0]}, k={k0}" + (
        f" of the last {window}" if window not in (None, k0) else ""
    )
    records = results["results"]
    sections = [
        (
            "Overall (step level at the threshold; episode outcomes, false alarms, delay; "
            f"{primary})",
            overall_table(records),
        ),
        (f"Per failure mode and benign variation ({primary})", per_mode_table(records)),
        (
            "Failure localisation (top entity at the first alarm; end effector unranked)",
            localisation_table(records),
        ),
    ]
    if "operating_points" in results:
        sections.append(
            (
                "Operating points (band, persistence k): episode detection per failure mode, "
                "false alarms per benign variation",
                operating_table(results["operating_points"]),
            )
        )
    return sections
