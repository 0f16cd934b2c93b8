"""One static HTML page (no server) with a benchmark's tables, plots and annotated videos
(``watchdog report --results DIR``, :mod:`watchdog.cli.report`).

The tables are rendered from the records of ``results.json`` by the functions that write
``results.md`` (:func:`watchdog.evaluation.tables.benchmark_sections`), and an ablation's from
``ablation.json`` (:func:`watchdog.evaluation.ablation.ablation_sections`); the Markdown files
are never read, so a stale or edited ``results.md`` cannot change the page.

Images and videos are referenced by relative paths inside DIR, so the folder can be copied or
opened straight from disk. A small inline script counts images that failed to load into
``<body data-broken-images=N>``, which the Chromium test reads from the rendered DOM.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path
from typing import Any

from watchdog.core.errors import DatasetError
from watchdog.evaluation.ablation import ablation_sections
from watchdog.evaluation.tables import COLUMNS, benchmark_sections
from watchdog.io.atomic import atomic_write_bytes, read_json

_CSS = """
body{font-family:system-ui,sans-serif;margin:2rem auto;max-width:1100px;color:#222;background:#fff}
table{border-collapse:collapse;margin:1rem 0;font-size:.85rem}
th,td{border:1px solid #bbb;padding:.25rem .5rem;text-align:right}
th:first-child,td:first-child{text-align:left}
th{background:#eef}
img{max-width:100%;border:1px solid #ddd;margin:.3rem}
.grid{display:flex;flex-wrap:wrap;gap:.5rem}
.grid figure{margin:0;width:48%}
video{max-width:100%}
.legend{display:grid;grid-template-columns:max-content 1fr;gap:.1rem 1rem;font-size:.85rem}
.legend dt{font-weight:600}.legend dd{margin:0}
"""

_CHECK = """
<script>
window.addEventListener('load', function () {
  var imgs = document.images, broken = 0;
  for (var i = 0; i < imgs.length; i++) { if (!imgs[i].complete || imgs[i].naturalWidth === 0) broken++; }
  document.body.setAttribute('data-broken-images', String(broken));
  document.body.setAttribute('data-images', String(imgs.length));
});
</script>
"""


_FIGURES = (
    "pr_curves.png",
    "metrics_bars.png",
    "episode_outcomes.png",
    "alpha_sweep.png",
    "few_shot.png",
)

_FIGURE_CAPTIONS = {
    "alpha_sweep.png": "alpha_sweep.png: episode detection rate and median delay against the "
    "nominal false-alarm rate as α sweeps, per detector and operating point (scores computed "
    "once; ring: the benchmark's α)",
    "calibration_maxima.png": "calibration_maxima.png: each calibration episode's maximum "
    "statistic against progress, coloured by controller phase; dashed: η, ringed: the maxima "
    "that set it",
}


def _figure(rel: str, wide: bool = False) -> str:
    text = html.escape(_FIGURE_CAPTIONS.get(rel, rel))
    style = " style='width:100%'" if wide else ""
    return f"<figure{style}><img src='{rel}' alt='{rel}'><figcaption>{text}</figcaption></figure>"


def _legend() -> str:
    """What each table column measures (the same specs the tables are built from)."""
    items = "".join(
        f"<dt>{html.escape(c.label)}</dt><dd>{html.escape(c.description)}</dd>" for c in COLUMNS
    )
    return (
        "<h3>Columns</h3><p>Episode rates are fractions of episodes; a failure episode is "
        "detected, alarmed early or missed, and an early alarm counts as a false alarm.</p>"
        f"<dl class='legend'>{items}</dl>"
    )


def markdown_table_to_html(md: str) -> str:
    """Convert a pipe table of ``tables.py`` (header, separator, rows) to HTML."""
    rows = [r.strip() for r in md.strip().splitlines() if r.strip().startswith("|")]
    if len(rows) < 2:
        return ""
    cells = [[_inline(c.strip()) for c in r.strip("|").split("|")] for r in rows]
    head = "".join(f"<th>{c}</th>" for c in cells[0])
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in cells[2:])
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _inline(cell: str) -> str:
    """Escape a cell; ``**x**`` (the best value of a column) becomes ``<b>x</b>``."""
    return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", html.escape(cell))


def _sections(sections: list[tuple[str, str]]) -> list[str]:
    """An ``<h2>`` and a table per ``(heading, table)``."""
    out: list[str] = []
    for heading, table in sections:
        out += [f"<h2>{html.escape(heading)}</h2>", markdown_table_to_html(table)]
    return out


def _benchmark(f: Path) -> tuple[dict[str, Any], list[str]]:
    """The records of a benchmark's ``results.json`` and the page's header and tables."""
    results = read_json(f)
    if not isinstance(results, dict) or "results" not in results:
        raise DatasetError(f"{f}: missing key 'results'; not a benchmark results.json")
    parts = [
        f"<h1>robot-watchdog benchmark: {html.escape(results.get('task', ''))}</h1>",
        f"<p>α = {results.get('alpha')}, seed = {results.get('seed')}, model seed = "
        f"{results.get('model_seed')}, sizes = "
        f"{html.escape(json.dumps(results.get('sizes', {})))}</p>",
    ]
    return results, [*parts, *_sections(benchmark_sections(results)), _legend()]


def _ablation(f: Path) -> list[str]:
    """The caption and tables of an ablation's ``ablation.json`` (``watchdog ablation``)."""
    abl = read_json(f)
    if not isinstance(abl, dict) or not {"alpha", "cells"} <= set(abl):
        raise DatasetError(f"{f}: missing key 'alpha' or 'cells'; not an ablation.json")
    caption, sections = ablation_sections(abl["cells"], abl["alpha"])
    return [f"<p>{html.escape(caption)}</p>", *_sections(sections)]


def build_report(results_dir: Path) -> Path:
    """Write ``results_dir/report.html`` and return its path.

    The directory is a benchmark output (``results.json``) or an ablation output
    (``ablation.json`` from ``watchdog ablation``), or both.
    """
    d = Path(results_dir)
    res_file, abl_file = d / "results.json", d / "ablation.json"
    if not (res_file.is_file() or abl_file.is_file()):
        raise DatasetError(
            f"{d}: no results.json or ablation.md (run 'watchdog benchmark --out {d}' first)"
        )
    results: dict[str, Any] = {}
    body = ["<h1>robot-watchdog ablation study</h1>"]
    if res_file.is_file():
        results, body = _benchmark(res_file)
    if abl_file.is_file():
        body += _ablation(abl_file)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>robot-watchdog report: {html.escape(results.get('task', ''))}</title>",
        f"<style>{_CSS}</style></head><body>",
        *body,
    ]
    parts += [*_plots(d), *_media(d), _CHECK, "</body></html>"]
    out = d / "report.html"
    atomic_write_bytes(out, "\n".join(parts).encode())
    return out


def _image(d: Path, p: Path) -> str:
    rel = p.relative_to(d).as_posix()
    return (
        f"<figure><img src='{rel}' alt='{p.stem}'><figcaption>{html.escape(p.stem)}</figcaption>"
        "</figure>"
    )


def _plots(d: Path) -> list[str]:
    """The benchmark's figures, the calibration maxima beside the score traces."""
    parts: list[str] = []
    figs = [p for p in _FIGURES if (d / p).is_file()]
    if figs:
        parts.append("<h2>Plots</h2><div class='grid'>")
        parts += [_figure(f, wide=f == "alpha_sweep.png") for f in figs]
        parts.append("</div>")
    traces = sorted((d / "traces").glob("*.png")) if (d / "traces").is_dir() else []
    maxima = (d / "calibration_maxima.png").is_file()
    if traces or maxima:
        # where the threshold comes from, next to the traces it is drawn on (issue 16, item 1)
        parts.append(
            "<h2>Where the threshold comes from; Score vs time (best detector), per mode</h2>"
            "<div class='grid'>"
        )
        if maxima:
            parts.append(_figure("calibration_maxima.png", wide=True))
        parts += [_image(d, t) for t in traces]
        parts.append("</div>")
    return parts


def _media(d: Path) -> list[str]:
    """The localisation confusion matrices and the annotated episode videos."""
    parts: list[str] = []
    confusions = sorted((d / "localisation").glob("*.png")) if (d / "localisation").is_dir() else []
    if confusions:  # issue #22: predicted (top entity at the first alarm) vs affected entity
        parts.append(
            "<h2>Failure localisation: predicted vs affected entity</h2><div class='grid'>"
        )
        parts += [_image(d, c) for c in confusions]
        parts.append("</div>")
    videos = sorted((d / "videos").glob("*.mp4")) if (d / "videos").is_dir() else []
    if videos:
        parts.append("<h2>Annotated episodes</h2><div class='grid'>")
        for v in videos:
            rel = v.relative_to(d).as_posix()
            poster = v.with_suffix(".png")
            ptag = f" poster='{poster.relative_to(d).as_posix()}'" if poster.is_file() else ""
            parts.append(
                f"<figure><video controls muted src='{rel}'{ptag}></video>"
                f"<figcaption>{html.escape(v.stem)}</figcaption></figure>"
            )
        parts.append("</div>")
    return parts
