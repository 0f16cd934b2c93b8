# Example CI workflow (GitHub Actions) for a project that ships its own failure detector and
# gates it with robot-watchdog's benchmark suite. Copy to .github/workflows/watchdog-gate.yml.
#
# The detector is registered through the `watchdog.detectors` entry point of *your* package, so
# no fork of robot-watchdog is needed; in your pyproject.toml:
#
#   [project.entry-points."watchdog.detectors"]
#   my-det = "my_pkg.detector:MyDetector"     # a watchdog.detectors.base.BaseDetector, name = "my-det"
#
# Once, on main, record the baseline and commit it (results.json + scores.npz, ~0.3 MB):
#
#   watchdog suite run v1-ci --detectors my-det --out baselines/v1-ci
#   git add baselines/v1-ci/results.json baselines/v1-ci/scores.npz
#
# The gate then regenerates the suite's simulated data, refuses it if any episode's sha256
# differs from the digests committed in robot-watchdog, re-runs the detector, and exits 3 when
# it got worse beyond its paired 95 % bootstrap interval on any task, failure mode or benign
# variation, printing one line per regression, e.g.
#
#   watchdog: regression: my-det on table_setting failure:drop: AUPR 0.612 -> 0.431
#     (change -0.181, paired 95% interval [-0.262, -0.097], B=1000, seed 0)
#
# (one line in the log). v1-ci takes a few minutes on 2 CPU cores, set-up excluded.
name: watchdog-gate
on:
  pull_request:
  push:
    branches: [main]
jobs:
  gate:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    env:
      MUJOCO_GL: egl          # offscreen MuJoCo (or osmesa with libosmesa6)
      OMP_NUM_THREADS: "1"
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install (CPU torch first, so pip does not pull a CUDA build)
        run: |
          sudo apt-get update && sudo apt-get install -y libegl1 libgl1
          pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
          # robot-watchdog from wherever you get it (a wheel, a git URL, a mirror), then yours
          pip install "robot-watchdog[sim,gnn] @ git+https://example.org/robot-watchdog.git"
          pip install -e .
      - name: Unit tests (may use watchdog.testing.asserts.assert_detector_not_worse)
        run: pytest -q
      - name: Regression gate on the v1-ci suite
        run: |
          watchdog suite run v1-ci --detectors my-det --out runs/v1-ci \
            --baseline baselines/v1-ci/results.json
      - name: Leaderboard of this run
        if: always()
        run: watchdog suite report runs/v1-ci --out runs/v1-ci/board
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: watchdog-v1-ci
          path: |
            runs/v1-ci/results.json
            runs/v1-ci/scores.npz
            runs/v1-ci/board/
