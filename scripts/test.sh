#!/usr/bin/env bash
# The test command: sets up what the tests need on a fresh Debian machine (Debian packages,
# a Python venv with the test oracles) and runs every check: rustfmt, clippy, all tests.
# Idempotent and quick when everything is already in place. CI (.ci/run) calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

# One cargo target directory outside the clone, reused between runs (and by CI).
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/uwrecon/target}"
mkdir -p "$CARGO_TARGET_DIR"
# A one-shot build gains nothing from incremental state, which is gigabytes per clone path.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
# Every clone path and flag change leaves its own artifacts behind in the shared directory; start
# over before it fills the disk (UW_TARGET_MAX_GB, default 30).
target_gb=$(du -s --block-size=1G "$CARGO_TARGET_DIR" | cut -f1)
free_gb=$(df --output=avail --block-size=1G "$CARGO_TARGET_DIR" | tail -1 | tr -d ' ')
if ((target_gb > ${UW_TARGET_MAX_GB:-30} || (free_gb < 8 && target_gb > 2))); then
  echo "== $CARGO_TARGET_DIR holds $target_gb GiB with $free_gb GiB free on its disk: cleaning it"
  rm -rf "$CARGO_TARGET_DIR" && mkdir -p "$CARGO_TARGET_DIR"
fi

# Debian packages the tests need, installed only where missing.
need_apt=()
python3 -c 'import venv, ensurepip' 2>/dev/null || need_apt+=(python3-venv)
command -v pkg-config >/dev/null || need_apt+=(pkg-config)
# DDS tests isolate themselves in a private network namespace: unshare + ip
command -v unshare >/dev/null || need_apt+=(util-linux)
command -v ip >/dev/null || need_apt+=(iproute2)
# wgpu on a machine without a GPU: Mesa's lavapipe (software Vulkan) and the Vulkan loader
compgen -G '/usr/share/vulkan/icd.d/lvp_icd.*.json' >/dev/null || need_apt+=(mesa-vulkan-drivers)
ldconfig -p | grep -q 'libvulkan\.so\.1' || need_apt+=(libvulkan1)
if ((${#need_apt[@]})); then
  echo "== installing Debian packages: ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi

# Python venv with the test oracles, rebuilt when requirements.txt changes.
req=tests/python/requirements.txt
stamp=.venv/.requirements.sha256
want=$(sha256sum "$req" | cut -d' ' -f1)
if [[ ! -x .venv/bin/python || "$(cat "$stamp" 2>/dev/null)" != "$want" ]]; then
  echo "== creating .venv with $(grep -v '^#' "$req" | tr '\n' ' ')"
  rm -rf .venv
  python3 -m venv .venv
  .venv/bin/pip install -q --no-cache-dir --disable-pip-version-check -r "$req"
  echo "$want" > "$stamp"
fi
export UW_PYTHON="$root/.venv/bin/python"
# The GPU backend's tests run on lavapipe here: a missing adapter fails them instead of skipping.
export UW_REQUIRE_GPU="${UW_REQUIRE_GPU:-1}"

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== cargo test"
cargo test --workspace --locked
