#!/usr/bin/env bash
# The GnnT study (paper Tables 1-4 and C.2) on both simulated tasks:
#   per task, generate one dataset (seeded), then one `watchdog benchmark` per model seed with
#   GnnT (cpu preset), every ablation, the learned baselines and TPC; then `watchdog ablation`
#   pools the seeds into the Table-3-shaped table, and `watchdog report` renders it.
# The tasks run in parallel (one torch thread each); the seeds of a task run in turn.
# Output: $OUT/<task>/data, $OUT/<task>/seed<k>/ (a benchmark each), $OUT/ablation.md,
#         $OUT/ablation.json, $OUT/report.html.
# Environment overrides: OUT, TASKS, SEEDS, DETECTORS, TRAIN, CALIB, TEST_PER_MODE, DATA_SEED.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/setup.sh

OUT=${OUT:-runs/ablation}
TASKS=${TASKS:-conveyor_sorting table_setting}
SEEDS=${SEEDS:-0 1 2}
DETECTORS=${DETECTORS:-gnnt:cpu,gnnt-transformer-only:cpu,gnnt-gnn-only:cpu,gnnt-mlp:cpu,gnnt-traj:cpu,gnnt-random-edges:cpu,gnnt-flow:cpu,ae-recon:cpu,logpzo:cpu,lopo:cpu,tpc,tpc:scene,ap-rms}
mkdir -p "$OUT"

run_task() {
  local task=$1 seed
  for seed in $SEEDS; do
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/watchdog benchmark --task "$task" \
      --data "$OUT/$task/data" --out "$OUT/$task/seed$seed" --detectors "$DETECTORS" \
      --seed "${DATA_SEED:-1}" --model-seed "$seed" --alpha 0.05 \
      --train "${TRAIN:-40}" --calib "${CALIB:-20}" --test-per-mode "${TEST_PER_MODE:-5}" \
      >"$OUT/$task/seed$seed.log" 2>&1
    echo "$task seed $seed: done ($OUT/$task/seed$seed/results.md)"
  done
}

t0=$(date +%s)
pids=()
for task in $TASKS; do
  mkdir -p "$OUT/$task"
  run_task "$task" &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done  # set -e: a failed task fails the script

runs=()
for task in $TASKS; do for seed in $SEEDS; do runs+=("$OUT/$task/seed$seed"); done; done
.venv/bin/watchdog ablation "${runs[@]}" --out "$OUT"
.venv/bin/watchdog report --results "$OUT"
echo "study: $(($(date +%s) - t0)) s; table: $OUT/ablation.md  report: $OUT/report.html"
