"""``watchdog suite report``: the Markdown and HTML leaderboard of a suite run.

Rows are detectors; columns are tasks × metrics (AUPR, max-MCC, detection rate, false-alarm
rate of the task's ``overall`` group), each ``value [lo, hi]`` with its 95 % bootstrap interval.
Per task, a second table gives AUPR per failure mode and the false-alarm rate per benign
variation. In every column the best value is **bold** only where the paired bootstrap interval
of (best − runner-up) excludes zero (:func:`~watchdog.evaluation.suite.gate.paired_deltas`); otherwise no
cell is marked.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from functools import cache
from pathlib import Path

from watchdog.evaluation.suite.bootstrap import METRICS, BootstrapSpec
from watchdog.evaluation.suite.gate import paired_deltas
from watchdog.evaluation.suite.results import SuiteRun
from watchdog.io.atomic import atomic_write_bytes

SHORT = {"aupr": "AUPR", "max_mcc": "max-MCC", "detection_rate": "det.", "false_alarm_rate": "FAR"}
Column = tuple[str, str, str]  # task, group, metric


def _spec(run: SuiteRun) -> BootstrapSpec:
    b = run.results["bootstrap"]
    return BootstrapSpec(B=int(b["B"]), seed=int(b["seed"]), level=float(b["level"]))


def _value(run: SuiteRun, det: str, col: Column) -> dict[str, float | None] | None:
    task, group, metric = col
    block = run.results["tasks"][task]["detectors"].get(det, {}).get("metrics", {}).get(group)
    return None if block is None else block.get(metric)


def best_marks(run: SuiteRun, columns: list[Column]) -> dict[Column, str | None]:
    """Per column, the detector marked best (None: none separated from its runner-up)."""
    spec = _spec(run)

    @cache  # one paired bootstrap per (task, pair); replicates are memoised on the run
    def deltas(
        task: str, a: str, b: str
    ) -> dict[str, dict[str, tuple[float, float, float, float]]]:
        return paired_deltas(run, a, run, b, task, spec)

    marks: dict[Column, str | None] = {}
    for col in columns:
        task, group, metric = col
        higher = METRICS[metric]
        vals = []
        for d in run.detectors(task):
            v = _value(run, d, col)
            x = None if v is None else v.get("value")
            if x is not None:
                vals.append((float(x), d))
        marks[col] = None
        if len(vals) < 2:
            continue
        vals.sort(key=lambda x: -x[0] if higher else x[0])
        (_, best), (_, runner) = vals[0], vals[1]
        got = deltas(task, runner, best).get(group, {}).get(metric)  # interval of best − runner
        if got is not None and ((got[2] > 0) if higher else (got[3] < 0)):
            marks[col] = best
    return marks


def _cell(v: dict[str, float | None] | None, bold: bool, wrap: Callable[[str], str]) -> str:
    if v is None or v.get("value") is None:
        return "–"
    ci = "" if v.get("lo") is None else f" [{v['lo']:.2f}, {v['hi']:.2f}]"
    return (wrap(f"{v['value']:.3f}") if bold else f"{v['value']:.3f}") + ci


def _tables(
    run: SuiteRun,
) -> list[tuple[str, list[str], list[list[tuple[dict | None, bool]]], list[str]]]:
    """(title, header, rows of (value, marked), detector names) of every table."""
    tasks = run.tasks
    dets = list(dict.fromkeys(d for t in tasks for d in run.detectors(t)))
    out = []
    cols: list[Column] = [(t, "overall", m) for t in tasks for m in METRICS]
    head = [f"{t} {SHORT[m]}" for t, _, m in cols]
    out.append(("Overall", head, cols))
    for t in tasks:
        groups = list(run.results["tasks"][t]["detectors"][run.detectors(t)[0]]["metrics"])
        tc: list[Column] = [(t, g, "aupr") for g in groups if g.startswith("failure:")]
        tc += [(t, g, "false_alarm_rate") for g in groups if g.startswith("benign:")]
        out.append(
            (
                f"{t}: per failure mode (AUPR) and benign variation (FAR)",
                [f"{g.split(':', 1)[1]} {SHORT[m]}" for _, g, m in tc],
                tc,
            )
        )
    tables = []
    for title, header, columns in out:
        marks = best_marks(run, columns)
        rows = [[(_value(run, d, c), marks[c] == d) for c in columns] for d in dets]
        tables.append((title, header, rows, dets))
    return tables


def _provenance(run: SuiteRun) -> list[str]:
    r = run.results
    m = r.get("machine", {})
    b = r["bootstrap"]
    return [
        f"Suite `{r['suite']}` (definition sha256 `{r['definition_sha256'][:12]}`), "
        f"α = {r['alpha']}, band `{r['band']}`, persist {r['persist']}.",
        f"Command: `{r.get('command') or 'watchdog suite run ' + r['suite']}`; started "
        f"{r.get('started_utc')}, {r.get('seconds', 0):.0f} s.",
        f"Machine: {m.get('processor', '?')}, {m.get('cpus', '?')} CPUs, {m.get('platform', '?')}, "
        f"Python {m.get('python', '?')}.",
        f"Intervals: {b['level']:.0%} percentile bootstrap over test episodes (resampled with "
        f"replacement within each test mode), B = {b['B']}, seed {b['seed']}. **Bold**: the best "
        "in its column, marked only where the paired bootstrap interval of (best − runner-up) "
        "excludes 0. AUPR and max-MCC are step level; det. = detection rate, FAR = false-alarm "
        "rate (episode level, watchdog/evaluation/metrics.py).",
    ]


def markdown(run: SuiteRun) -> str:
    lines = [f"# Leaderboard: suite {run.suite}", ""] + [f"{p}  " for p in _provenance(run)]
    for title, header, rows, dets in _tables(run):
        lines += ["", f"## {title}", "", "| detector | " + " | ".join(header) + " |"]
        lines.append("|---" * (len(header) + 1) + "|")
        for d, row in zip(dets, rows, strict=True):
            cells = [_cell(v, b, lambda s: f"**{s}**") for v, b in row]
            lines.append(f"| {d} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_table(run: SuiteRun) -> str:
    """The overall table alone (what ``suite run`` prints)."""
    _title, header, rows, dets = _tables(run)[0]
    lines = ["| detector | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for d, row in zip(dets, rows, strict=True):
        lines.append(
            f"| {d} | " + " | ".join(_cell(v, b, lambda s: f"**{s}**") for v, b in row) + " |"
        )
    return "\n".join(lines)


def to_html(run: SuiteRun) -> str:
    e = html.escape
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>Leaderboard: suite {e(run.suite)}</title><style>body{{font-family:sans-serif;"
        "margin:2em}table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:4px 8px;text-align:right;white-space:nowrap}td:first-child{text-align:left}"
        "strong{color:#064}</style></head><body>",
        f"<h1>Leaderboard: suite {e(run.suite)}</h1>",
    ]
    parts += [
        f"<p>{e(p).replace('**Bold**', '<strong>Bold</strong>')}</p>" for p in _provenance(run)
    ]
    for title, header, rows, dets in _tables(run):
        parts.append(f"<h2>{e(title)}</h2><table><tr><th>detector</th>")
        parts += [f"<th>{e(h)}</th>" for h in header]
        parts.append("</tr>")
        for d, row in zip(dets, rows, strict=True):
            cells = "".join(
                f"<td>{_cell(v, b, lambda s: f'<strong>{s}</strong>')}</td>" for v, b in row
            )
            parts.append(f"<tr><td>{e(d)}</td>{cells}</tr>")
        parts.append("</table>")
    parts.append("</body></html>\n")
    return "".join(parts)


def write_leaderboard(run: SuiteRun, out: Path) -> tuple[Path, Path]:
    """Write ``leaderboard.md`` and ``leaderboard.html`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, page = out / "leaderboard.md", out / "leaderboard.html"
    atomic_write_bytes(md, markdown(run).encode())
    atomic_write_bytes(page, to_html(run).encode())
    return md, page
