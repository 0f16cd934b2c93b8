"""Lazy imports defer heavy dependencies, never dodge a cycle (issue 15).

The import-linter contracts of ``pyproject.toml`` (run by ``scripts/test.sh``) forbid upward
imports and cycles, lazy imports included. What they cannot see is *why* an import sits inside
a function. The rule here: a function-level import of one of our modules is allowed only when
importing that module loads a heavy third-party package (torch, MuJoCo, OpenCV, gymnasium, ...)
that the importing module does not already load. Anything else belongs at the top of the file,
where the reader and the layer contracts see it.

Each module's import is measured in a fresh interpreter, so the check is exact, not a guess from
the source.

The CLI verbs (``watchdog.cli``) are exempt: each imports its library stage inside ``run``, so
building the command tree (``watchdog --help``, every parse) never imports every stage. That
cannot hide a cycle: the CLI is the top layer and nothing in the packages imports it (checked
below, and by the layers contract).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("watchdog", "sim_tasks", "failure_injectors")
HEAVY = (
    "torch",
    "torch_geometric",
    "mujoco",
    "cv2",
    "transformers",
    "sam2",
    "pyarrow",
    "ray",
    "gymnasium",
    "matplotlib",
    "safetensors",
    "zuko",
    "ot",
    "mediapy",
    "imageio_ffmpeg",
    "av",
    "sklearn",
    "hydra",
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(importer: str, is_pkg: bool, level: int, module: str | None) -> str:
    base = importer.split(".") if is_pkg else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def lazy_imports() -> dict[str, set[tuple[str, int]]]:
    """``{importer: {(imported module, line), ...}}`` for every function-level import."""
    found: dict[str, set[tuple[str, int]]] = {}
    for pkg in FIRST_PARTY:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if path.name == "__main__.py":
                continue
            name = _module_name(path)
            for fn in ast.walk(ast.parse(path.read_text())):
                if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                for node in ast.walk(fn):
                    mods: list[str] = []
                    if isinstance(node, ast.ImportFrom):
                        mod = (
                            _resolve(name, path.name == "__init__.py", node.level, node.module)
                            if node.level
                            else node.module or ""
                        )
                        mods = [mod]
                    elif isinstance(node, ast.Import):
                        mods = [a.name for a in node.names]
                    for m in mods:
                        if m.split(".")[0] in FIRST_PARTY:
                            found.setdefault(name, set()).add((m, node.lineno))
    return found


@cache
def heavy_loaded(module: str) -> frozenset[str]:
    """The heavy top-level packages that ``import module`` loads, in a fresh interpreter."""
    code = (
        "import importlib, json, sys; importlib.import_module(sys.argv[1]); "
        f"print(json.dumps(sorted(m for m in sys.modules if '.' not in m and m in {HEAVY!r})))"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run(
        [sys.executable, "-c", code, module],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        check=False,
    )
    assert out.returncode == 0, f"import {module} failed: {out.stderr.strip().splitlines()[-1:]}"
    return frozenset(json.loads(out.stdout))


def test_the_scan_finds_lazy_imports_of_each_kind() -> None:
    """The AST scan itself works (else the real check below would pass vacuously)."""
    found = lazy_imports()
    # a known, justified one: the policies load gymnasium (through the envs) only for rollouts
    assert "sim_tasks.envs" in {m for m, _ in found["sim_tasks.policies"]}
    assert "gymnasium" in heavy_loaded("sim_tasks.envs") - heavy_loaded("sim_tasks.policies")
    assert _resolve("sim_tasks.envs.wrappers", False, 1, "env") == "sim_tasks.envs.env"
    assert _resolve("watchdog.perception", True, 1, "tracks") == "watchdog.perception.tracks"
    assert _resolve("watchdog.formats.lerobot", False, 2, "io") == "watchdog.io"


def test_nothing_below_the_cli_imports_it() -> None:
    for pkg in FIRST_PARTY:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            name = _module_name(path)
            if name.startswith("watchdog.cli"):
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                mods = (
                    [node.module or ""]
                    if isinstance(node, ast.ImportFrom)
                    else [a.name for a in node.names]
                    if isinstance(node, ast.Import)
                    else []
                )
                assert not any(m.startswith("watchdog.cli") for m in mods), (
                    f"{name} imports the CLI"
                )


def test_every_lazy_import_defers_a_heavy_dependency() -> None:
    unjustified = []
    for importer, imports in sorted(lazy_imports().items()):
        if importer.startswith("watchdog.cli"):
            continue
        already = heavy_loaded(importer)
        for module, line in sorted(imports):
            extra = heavy_loaded(module) - already
            if not extra:
                unjustified.append(
                    f"{importer}:{line} imports {module} inside a function, but that loads "
                    f"nothing heavy beyond {importer}'s own imports: move it to the top"
                )
    assert not unjustified, "\n".join(unjustified)
