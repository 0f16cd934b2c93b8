#!/usr/bin/env bash
# The main job, end to end, on the embedded default (set-up included):
#   generate a small table-setting dataset in MuJoCo (rendered, with injected failures and benign
#   variations) -> fit TPC (image and scene frames), GnnT (cpu preset) and AP-RMS -> calibrate
#   (conformal, alpha 0.1, on 30 nominal episodes so that the threshold is the 3rd largest
#   calibration maximum, not the largest; README "Choosing alpha and the calibration size"),
#   with the paper's flat band at persistence 1 and 3 -> evaluate (with the alpha sweep and the
#   calibration-maximum diagnostic) -> write the report into runs/demo/ and print the results
#   tables. BANDS=max,progress adds the progress band, whose out-of-fold reference costs K = 3
#   more fits per detector (GnnT's dominate, about 2 of its fits more). The full GnnT study
#   (ablations, learned baselines, seeds, both tasks) is scripts/ablation.sh.
# Environment overrides: OUT, DETECTORS, TRAIN, CALIB, TEST_PER_MODE, WORKERS, SEED, ALPHA,
# BANDS, PERSIST.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
t0=$(date +%s)
source scripts/setup.sh
t1=$(date +%s)

OUT=${OUT:-runs/demo}
DETECTORS=${DETECTORS:-tpc,tpc:scene,gnnt:cpu,ap-rms}
WORKERS=${WORKERS:-$(nproc)}
.venv/bin/watchdog benchmark --task table_setting --out "$OUT" --detectors "$DETECTORS" \
  --train "${TRAIN:-25}" --calib "${CALIB:-30}" --test-per-mode "${TEST_PER_MODE:-2}" \
  --video --workers "$WORKERS" --seed "${SEED:-0}" --alpha "${ALPHA:-0.1}" \
  --bands "${BANDS:-max}" --persist "${PERSIST:-1,3}"
.venv/bin/watchdog report --results "$OUT"
t2=$(date +%s)
echo
echo "set-up: $((t1 - t0)) s, run: $((t2 - t1)) s"
echo "results: $OUT/results.md  report: $OUT/report.html"
