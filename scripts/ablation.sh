#!/usr/bin/env bash
# The GnnT study (paper Tables 1-4 and C.2) on both simulated tasks:
#   per task, generate one dataset (seeded); then one `watchdog benchmark` per (task, model seed)
#   with GnnT (cpu preset), every ablation, the learned baselines and TPC, JOBS at a time (one
#   torch thread each); then `watchdog ablation` pools the seeds into the Table-3-shaped table
#   and `watchdog report` renders it.
# Output: $OUT/<task>/data, $OUT/<task>/seed<k>/ (a benchmark each, log beside it),
#         $OUT/ablation.md, $OUT/ablation.json, $OUT/report.html.
# Environment overrides: OUT, TASKS, SEEDS, DETECTORS, TRAIN, CALIB, TEST_PER_MODE, DATA_SEED,
#   JOBS (default: the number of cores).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/setup.sh

export OUT=${OUT:-runs/ablation}
TASKS=${TASKS:-table_setting conveyor_sorting}
SEEDS=${SEEDS:-0 1 2}
export DETECTORS=${DETECTORS:-gnnt:cpu,gnnt-transformer-only:cpu,gnnt-gnn-only:cpu,gnnt-mlp:cpu,gnnt-traj:cpu,gnnt-random-edges:cpu,gnnt-flow:cpu,ae-recon:cpu,logpzo:cpu,lopo:cpu,tpc,tpc:scene,ap-rms}
JOBS=${JOBS:-$(nproc)}
t0=$(date +%s)

# Datasets first, one task at a time: two seeds of a task must not generate the same one.
for task in $TASKS; do
  if [[ ! -f "$OUT/$task/data/train.h5" ]]; then
    .venv/bin/watchdog generate --task "$task" --out "$OUT/$task/data" --seed "${DATA_SEED:-1}" \
      --train "${TRAIN:-40}" --calib "${CALIB:-20}" --test-per-mode "${TEST_PER_MODE:-5}"
  fi
done

run_one() {  # task seed
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/watchdog benchmark --task "$1" \
    --data "$OUT/$1/data" --out "$OUT/$1/seed$2" --detectors "$DETECTORS" \
    --model-seed "$2" --alpha 0.05 --bands max --persist 1 >"$OUT/$1/seed$2.log" 2>&1
  echo "$1 seed $2: done ($OUT/$1/seed$2/results.md)"
}
export -f run_one

runs=()
for task in $TASKS; do for seed in $SEEDS; do runs+=("$OUT/$task/seed$seed"); done; done
# xargs exits non-zero when any job fails, and set -e stops the script there.
for r in "${runs[@]}"; do
  task=$(basename "$(dirname "$r")")
  echo "$task ${r##*seed}"
done | xargs -P "$JOBS" -L 1 bash -c 'run_one "$0" "$1"'

.venv/bin/watchdog ablation "${runs[@]}" --out "$OUT"
.venv/bin/watchdog report --results "$OUT"
echo "study: $(($(date +%s) - t0)) s; table: $OUT/ablation.md  report: $OUT/report.html"
