#!/usr/bin/env bash
# The GPU runs that benchmarks/README.md still needs, one step per invocation. On the
# device machine, in the repo root, with .whl carried (and .gl, the GL loader .debs of the
# device README, for the rendered frame):
#   bash benchmarks/run_gpu.sh STEP [OUT]
#   reaching    jaxps run reaching --backend mjx (full setting), then with --efficient
#   rollouts    benchmarks/rollout_counts.py --task reaching --tasks 50 --efficient (MJX)
#   throughput  benchmarks/throughput.py --profile (MJX on the GPU and MuJoCo's C engine on
#               all CPU cores, batches 16 ... 16384)
#   scaling     benchmarks/scaling.py on the planar arm (learners up to 65536)
#   all         throughput (batches 1024 and 16384), then reaching and rollouts side by
#               side (two processes), then scaling: the whole list in one call, the
#               shortest and most needed first (a call cut at its limit keeps those)
# reaching and rollouts only count rollouts, so they may share one GPU as two processes;
# throughput and scaling time things: run each alone.
set -euo pipefail
step=${1:?step: reaching|throughput|rollouts|scaling|all}
out=${2:-${OUT:-results/gpu}}
export PYTHONUNBUFFERED=1
here=$(dirname "$0")
source "$here/gpu_setup.sh" > /dev/null
mkdir -p "$out"
run() {
  case "$1" in
    reaching)
      for flag in --efficient ""; do
        dir="$out/reaching${flag:+-efficient}"
        resume=(); [ -f "$dir/checkpoint.npz" ] && resume=(--resume)
        python3 -m jaxps run reaching --backend mjx $flag --out "$dir" "${resume[@]}"
      done ;;
    throughput) python3 "$here/throughput.py" --profile ${THROUGHPUT_BATCHES:+--batches $THROUGHPUT_BATCHES} \
                  --out "$out/throughput.json" ;;
    rollouts) python3 "$here/rollout_counts.py" --task reaching --tasks 50 --efficient \
                --out "$out/rollout_counts_reaching.json" ;;
    scaling) python3 "$here/scaling.py" --task planar-arm \
               --sizes 8 64 512 4096 16384 65536 --out "$out/scaling.json" ;;
    *) echo "unknown step $1" >&2; return 2 ;;
  esac 2>&1 | { grep -v "warp" || true; }
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
if [ "$step" = all ]; then
  # a failed step is reported in its log and does not stop the ones after it
  (export THROUGHPUT_BATCHES="1024 16384"; run throughput > "$out/throughput.log" 2>&1) || true
  (export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45; run reaching > "$out/reaching.log" 2>&1) &
  (export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45; run rollouts > "$out/rollouts.log" 2>&1) || true
  wait || true
  run scaling > "$out/scaling.log" 2>&1 || true
else
  run "$step"
fi
