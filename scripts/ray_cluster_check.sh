#!/usr/bin/env bash
# Generation on a Ray cluster, checked on one machine: start a Ray head (and its worker) on
# loopback, run `watchdog generate --executor ray` against it through RAY_ADDRESS, run the same
# generation locally (process pool), and check that both datasets hold the same episodes (every
# episode's digest in every split file, the manifest's episode and video sha256s, the mp4 bytes).
#
#   scripts/ray_cluster_check.sh OUT_DIR [extra `watchdog generate` arguments]
#
# e.g. `scripts/ray_cluster_check.sh /tmp/raycheck --video`. Writes OUT_DIR/ray and
# OUT_DIR/local; exits 1 if they differ. The head is this script's own `ray start --block`
# process (its own session, temporary directory and ports), stopped on exit; `ray stop` is never
# called, so no other Ray instance on the machine is touched. docs/performance.md, "Generation on
# a Ray cluster", explains the commands for a real cluster.
set -euo pipefail

OUT=${1:?usage: $0 OUT_DIR [generate arguments]}
shift
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PY" ] || PY=$(command -v python)
RAY=$(dirname "$PY")/ray
[ -x "$RAY" ] || { echo "ray_cluster_check: no ray command next to $PY (pip install 'robot-watchdog[dist]')" >&2; exit 2; }
export MUJOCO_GL=${MUJOCO_GL:-egl}

free_port() { "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
PORT=$(free_port)
TMP=$(mktemp -d /tmp/rwray.XXXXXX)  # short: Ray's unix socket paths must stay under 108 bytes
HEAD_PID=""
cleanup() {
  if [ -n "$HEAD_PID" ] && kill -0 "$HEAD_PID" 2>/dev/null; then
    kill -TERM "$HEAD_PID"  # `ray start --block` stops the processes it started
    for _ in $(seq 1 60); do kill -0 "$HEAD_PID" 2>/dev/null || break; sleep 0.5; done
    kill -0 "$HEAD_PID" 2>/dev/null && kill -KILL -- "-$HEAD_PID" 2>/dev/null || true
  fi
  rm -rf "$TMP"
}
trap cleanup EXIT

rm -rf "$OUT/ray" "$OUT/local"
mkdir -p "$OUT"
# One node: head and worker in one. --num-cpus 2: two episodes at a time.
setsid "$RAY" start --head --block --node-ip-address=127.0.0.1 --port="$PORT" \
  --num-cpus=2 --include-dashboard=false --dashboard-port="$(free_port)" \
  --disable-usage-stats --temp-dir="$TMP" \
  >"$OUT/ray-head.log" 2>&1 &
HEAD_PID=$!
export RAY_ADDRESS=127.0.0.1:$PORT
T0=$SECONDS
until grep -q "Ray runtime started" "$OUT/ray-head.log" 2>/dev/null; do
  kill -0 "$HEAD_PID" 2>/dev/null || { echo "ray_cluster_check: the Ray head exited (see $OUT/ray-head.log)" >&2; exit 2; }
  [ $((SECONDS - T0)) -gt 240 ] && { echo "ray_cluster_check: the Ray head did not come up in 240 s" >&2; exit 2; }
  sleep 1
done
timeout 120 "$PY" -c 'import ray; ray.init(log_to_driver=False); assert ray.cluster_resources().get("CPU", 0) >= 2' \
  || { echo "ray_cluster_check: cannot connect to the Ray head at $RAY_ADDRESS" >&2; exit 2; }
echo "ray head up at $RAY_ADDRESS"

ARGS=(--task conveyor_sorting --seed 5 --train 2 --calib 1 --test-per-mode 1 --failures drop,swap --benign lighting "$@")
"$PY" -m watchdog.cli generate "${ARGS[@]}" --out "$OUT/ray" --executor ray --workers 2 >"$OUT/ray.json" 2>"$OUT/ray.err"
env -u RAY_ADDRESS "$PY" -m watchdog.cli generate "${ARGS[@]}" --out "$OUT/local" --workers 2 >"$OUT/local.json" 2>"$OUT/local.err"

"$PY" - "$OUT" <<'EOF'
import hashlib, json, sys
from pathlib import Path
from watchdog.io.dataset import load_split

out = Path(sys.argv[1])
def fingerprint(d: Path) -> dict:
    rows = json.loads((d / "manifest.json").read_text())["episodes"]
    videos = {r["video"]: hashlib.sha256((d / r["video"]).read_bytes()).hexdigest()
              for r in rows if r["video"]}
    return {
        "splits": {s: [e.digest() for e in load_split(d / f"{s}.h5")] for s in ("train", "calib", "test")},
        "manifest": [(r["episode_id"], r["sha256"], r["video_sha256"]) for r in rows],
        "videos": videos,
    }
a, b = fingerprint(out / "ray"), fingerprint(out / "local")
n = len(a["manifest"])
if a != b:
    print(f"ray_cluster_check: the Ray cluster's {n} episodes differ from the local run's")
    sys.exit(1)
print(f"identical: {n} episodes, {len(a['videos'])} videos (Ray cluster at {__import__('os').environ['RAY_ADDRESS']} vs local)")
EOF
