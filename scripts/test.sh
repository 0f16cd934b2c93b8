#!/usr/bin/env bash
# Set up (see setup.sh), lint (ruff, mypy, the import-linter layer contracts), run the whole test
# suite, then the detector regression gate:
# `watchdog suite run v1-ci` for TPC and AE-Recon (cpu preset) against the committed baseline
# (watchdog/evaluation/suite/baselines/v1-ci). The gate exits 3, one line per regression, when a change made
# either detector worse beyond its paired bootstrap interval on any task, failure mode or benign
# variation; same seeds give identical scores, so an unchanged detector passes trivially.
# SUITE_GATE=0 skips the gate (e.g. while iterating on one test file).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check . >/dev/null || { echo "ruff format would change files: run .venv/bin/ruff format ." >&2; exit 1; }
.venv/bin/mypy
.venv/bin/lint-imports --no-cache  # the layers of pyproject.toml [tool.importlinter] (README "Project layout")
.venv/bin/python -m pytest "$@"
if [[ "${SUITE_GATE:-1}" != 0 ]]; then
  t0=$(date +%s)
  OMP_NUM_THREADS=1 .venv/bin/watchdog suite run v1-ci --out runs/ci/v1-ci \
    --detectors tpc,ae-recon:cpu --baseline watchdog/evaluation/suite/baselines/v1-ci/results.json
  echo "suite gate (v1-ci): $(($(date +%s) - t0)) s"
fi
