#!/usr/bin/env bash
# The GPU runs that benchmarks/README.md still needs, one step per device call (each fits
# the 10-minute limit of a call). On the device machine, in the repo root, with .whl
# carried (and .gl, the GL loader .debs of the device README, for the rendered frame):
#   bash benchmarks/run_gpu.sh STEP [OUT]
#   reaching    jaxps run reaching (full setting; --resume continues a cut run)
#   throughput  benchmarks/throughput.py (batches 16, 1024, 16384)
#   rollouts    benchmarks/rollout_counts.py --task reaching --tasks 50
#   scaling     benchmarks/scaling.py on the planar arm (learners up to 65536)
# reaching and rollouts only count rollouts, so they may share one GPU as two processes:
#   export XLA_PYTHON_CLIENT_MEM_FRACTION=0.4; source benchmarks/gpu_setup.sh
#   bash benchmarks/run_gpu.sh reaching R & bash benchmarks/run_gpu.sh rollouts R; wait
# throughput and scaling time things: run each alone.
set -euo pipefail
step=${1:?step: reaching|throughput|rollouts|scaling}
out=${2:-${OUT:-results/gpu}}
export PYTHONUNBUFFERED=1
source "$(dirname "$0")/gpu_setup.sh" > /dev/null
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
case "$step" in
  reaching)
    resume=(); [ -f "$out/reaching/checkpoint.npz" ] && resume=(--resume)
    python3 -m jaxps.cli run reaching --out "$out/reaching" "${resume[@]}" ;;
  throughput) python3 benchmarks/throughput.py --out "$out/throughput.json" ;;
  rollouts) python3 benchmarks/rollout_counts.py --task reaching --tasks 50 \
              --out "$out/rollout_counts_reaching.json" ;;
  scaling) python3 benchmarks/scaling.py --task planar-arm --sizes 8 64 512 4096 16384 65536 \
             --out "$out/scaling.json" ;;
  *) echo "unknown step $step" >&2; exit 2 ;;
esac 2>&1 | grep -v "warp"
