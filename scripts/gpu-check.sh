#!/usr/bin/env bash
# Checks and times the GPU backend on a machine with a GPU, from the kit scripts/gpu-kit.sh made
# (no Rust toolchain or network needed there). Writes its logs and JSON to OUT ($OUT, else
# ./gpu-check-out), at most 8 files, each as soon as its step ends.
#
#   quick (an estimated 4 min on a datacenter GPU): the adapter, uw_nerf's GPU-vs-CPU equality tests
#         (UW_REQUIRE_GPU=1), the GPU benchmarks, and 60 s of training on the bundled dive
#         scored on its held-out frames at 30 s and 60 s (the issue's goal: cSNR >= 15 dB
#         within 60 s).
#   table (an estimated 7 min): the quality-vs-time table, 300 s on the GPU scored at 30, 60, 120 and
#         300 s, and 60 s on the same machine's CPU cores for comparison.
#
# Knobs for a trial run on a slow adapter: GPU_CHECK_SECONDS (training seconds of quick),
# GPU_CHECK_HOLDOUT (0: no held-out scoring), GPU_CHECK_TESTS (the test filter, "gpu").
set -uo pipefail
cd "$(dirname "$0")/.."
mode="${1:-quick}"
out="${2:-${OUT:-$PWD/gpu-check-out}}"
kit=gpu-kit
mkdir -p "$out"
[[ -x "$kit/bin/uwrecon" ]] || { echo "gpu-check: no $kit/bin/uwrecon: run scripts/gpu-kit.sh first and carry $kit" >&2; exit 2; }
holdout="${GPU_CHECK_HOLDOUT:-8}"
failed=0

# A step: its name, a time limit in seconds, the command; output to OUT/NAME.log.
step() {
  local name=$1 limit=$2
  shift 2
  echo "== $name (limit ${limit} s): $*"
  local t0=$SECONDS
  timeout --kill-after=10 "$limit" "$@" >"$out/$name.log" 2>&1
  local rc=$?
  echo "== $name: rc $rc after $((SECONDS - t0)) s"
  ((rc == 0)) || failed=1
  tail -n 25 "$out/$name.log"
  return 0
}

{
  echo "kit commit: $(cat "$kit/commit" 2>/dev/null)"
  date -u
  uname -a
  nproc
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv
  # The Vulkan loader, from the kit where the machine has none.
  if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then
    echo "no Vulkan loader: unpacking $kit/gl"
    for f in "$kit"/gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
  fi
  ldconfig -p | grep 'libvulkan\.so\.1'
} >"$out/env.log" 2>&1
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [[ -z "${VK_DRIVER_FILES:-}" && -f "$nvidia_icd" ]]; then
  export VK_DRIVER_FILES="$nvidia_icd"
  export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
fi
echo "VK_DRIVER_FILES=${VK_DRIVER_FILES:-}" >>"$out/env.log"
cat "$out/env.log"

# Training on the bundled dive: NAME SECONDS EVAL_AT BACKEND; the summary to OUT/NAME.json.
train() {
  local name=$1 seconds=$2 eval_at=$3 backend=$4
  rm -rf "/tmp/gpu-check-$name"
  step "$name" $((seconds * 2 + 120)) sh -c "'$kit/bin/uwrecon' train '$kit/dive' --out '/tmp/gpu-check-$name' \
    --backend $backend --time-budget $seconds --eval-at $eval_at --holdout $holdout \
    --checkpoint-every 0 --json --quiet >'$out/$name.json'"
}

case "$mode" in
  quick)
    export UW_REQUIRE_GPU=1
    step tests 240 "$kit/bin/uw_nerf-tests" "${GPU_CHECK_TESTS:-gpu}"
    step bench 180 "$kit/bin/nerf-bench" --bench gpu
    train train-gpu-60 "${GPU_CHECK_SECONDS:-60}" 30 gpu
    ;;
  table)
    train train-gpu-300 300 30,60,120 gpu
    train train-cpu-60 60 30 cpu
    ;;
  *)
    echo "gpu-check: unknown mode $mode (quick or table)" >&2
    exit 2
    ;;
esac
echo "== gpu-check $mode: $([[ $failed == 0 ]] && echo all steps passed || echo SOME STEPS FAILED); files in $out"
exit $failed
