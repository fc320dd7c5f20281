#!/usr/bin/env bash
# The GPU machine's measurements, one stage per device call (each fits the 10-minute call limit
# once MuJoCo Warp's kernels are compiled; the first CUDA run compiles them for ~6 min, so run
# `warm` first and keep the machine warm between calls). Figures go to $OUT/<stage>.json and the
# log to $OUT/<stage>.log.
#
#   bash tools/gpu_session.sh warm      # compile every kernel: quick bench, both objects, 2 worlds
#   bash tools/gpu_session.sh steps     # world-steps/s at 1..8192 worlds, 300- and 2,000-node boxes
#   bash tools/gpu_session.sh battery [N]  # the four-test battery of N (50) grasps on Warp, box300;
#                                       # estimated ~10 min on an H100 for 50: killed at 570 s so the
#                                       # log still comes back (then run N=25 and say so)
#   bash tools/gpu_session.sh parity    # 50 prism grasps, pickup, Warp vs MuJoCo C on all cores
#   bash tools/gpu_session.sh plugin    # co-rotational cost ratio, C and Warp
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-session}
mkdir -p "$OUT"
export PYTHONPATH=${PYTHONPATH:-}:$PWD PYTHONUNBUFFERED=1 MUJOCO_GL=${MUJOCO_GL:-egl}
stage=${1:?usage: gpu_session.sh warm|steps|battery|parity|plugin}
run() { python3 "$@" 2>&1 | grep -v "^Module .* load on device" | tee "$OUT/$stage.log"; }
case "$stage" in
  warm) run tools/bench_warp.py --nworld 2 --grasps 0 --c-steps 20 --json "$OUT/warm.json" ;;
  steps) run tools/bench_warp.py --nworld 1 64 512 2048 8192 --grasps 0 --json "$OUT/steps.json" ;;
  battery) timeout 570 python3 tools/bench_warp.py --objects box300 --nworld 64 --grasps "${2:-50}" --json "$OUT/battery.json" 2>&1 \
             | grep -v "^Module .* load on device" | tee "$OUT/$stage.log" ;;
  parity) run tools/parity_warp.py --grasps 50 --tests pickup --json "$OUT/parity.json" ;;
  plugin) run tools/bench_plugin.py --nworld 1024 --json "$OUT/plugin.json" ;;
  *) echo "gpu_session.sh: unknown stage $stage" >&2; exit 2 ;;
esac
