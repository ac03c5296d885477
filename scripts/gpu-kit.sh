#!/usr/bin/env bash
# Packs everything scripts/gpu-check.sh needs on a GPU machine that has no Rust toolchain and no
# network (such as the lent `device` machines): stripped builds of `uwrecon`, of the NeRF
# benchmark and of uw_nerf's unit tests (the GPU-vs-CPU equality tests), the raw-frame dataset
# of the bundled dive, and the Vulkan loader's Debian packages. Writes gpu-kit/ (git-ignored,
# about 60 MiB less than the 64 MiB a device call may carry) and prints its size.
#
#   scripts/gpu-kit.sh            # here, once (incremental builds: a minute when warm)
#   scripts/gpu-check.sh [quick|full] [OUT]   # there, with gpu-kit/ carried beside the tree
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/uwrecon/target}"
kit=gpu-kit
rm -rf "$kit"
mkdir -p "$kit/bin" "$kit/gl"

# The executables a cargo build reports, one per line (compiler messages as JSON on stdout).
executables() {
  python3 -c '
import json, sys
for line in sys.stdin:
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable"):
        print(m["target"]["name"], str(m["profile"]["test"]).lower(), m["executable"])
'
}

echo "== building uwrecon (release)"
cargo build --release --locked -p uwrecon --bin uwrecon --message-format=json-render-diagnostics |
  executables >"$kit/built.txt"
echo "== building the nerf benchmark (release)"
cargo bench --locked -p uw_nerf --bench nerf --no-run --message-format=json-render-diagnostics |
  executables >>"$kit/built.txt"
echo "== building uw_nerf's unit tests"
cargo test --locked -p uw_nerf --lib --no-run --message-format=json-render-diagnostics |
  executables >>"$kit/built.txt"
while read -r name is_test path; do
  case "$name/$is_test" in
    uwrecon/false) dest=uwrecon ;;
    nerf/*) dest=nerf-bench ;;
    uw_nerf/true) dest=uw_nerf-tests ;;
    *) continue ;;
  esac
  cp "$path" "$kit/bin/$dest"
  strip "$kit/bin/$dest"
done <"$kit/built.txt"
rm "$kit/built.txt"
for b in uwrecon nerf-bench uw_nerf-tests; do
  [[ -x "$kit/bin/$b" ]] || { echo "gpu-kit: no $b was built" >&2; exit 1; }
done

echo "== the bundled dive's raw frames as a dataset"
"$kit/bin/uwrecon" keyframes bags/dive_jpeg.mcap --no-enhance --all-frames --quiet --out "$kit/dive"

echo "== the Vulkan loader (unpacked there only where the machine has none)"
# The device README's list: the loader and the GL dispatch libraries NVIDIA's ICD needs.
(cd "$kit/gl" && apt-get download -q libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)

git rev-parse --short HEAD >"$kit/commit"
size_mib=$(du -sm "$kit" | cut -f1)
echo "== $kit: ${size_mib} MiB at $(cat "$kit/commit")"
((size_mib < 60)) || { echo "gpu-kit: over 60 MiB, too large to carry" >&2; exit 1; }
