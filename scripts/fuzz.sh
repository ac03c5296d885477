#!/usr/bin/env bash
# Runs every fuzz target (fuzz/libfuzzer, bodies in fuzz/src/lib.rs) for a bounded time with
# libFuzzer and AddressSanitizer, starting from the seed corpus (made from the bundled bags,
# the shipped params files and small models; see fuzz/src/seeds.rs).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET (default 60)] [TARGET ...]
#
# Installs cargo-fuzz when missing. Uses a nightly toolchain when one is installed, else the
# stable one with RUSTC_BOOTSTRAP=1 (sanitizers need -Z flags). The growing corpus stays in
# fuzz/libfuzzer/corpus/TARGET (not committed); a crashing input lands in
# fuzz/libfuzzer/artifacts/TARGET/ and should be copied to fuzz/regressions/TARGET/, where
# the uw_fuzz unit test replays it on every test run. Prints executions and crashes per target.
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
shift || true
targets=("$@")
((${#targets[@]})) || targets=(cdr mcap image_raw image_compressed params_yaml checkpoint transforms_json)

command -v cargo-fuzz >/dev/null || cargo install --locked cargo-fuzz@0.13.2
if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  fuzz=(cargo +nightly fuzz)
else
  export RUSTC_BOOTSTRAP=1
  fuzz=(cargo fuzz)
fi
dir=fuzz/libfuzzer
seeds=$(mktemp -d)
trap 'rm -rf "$seeds"' EXIT
cargo run --quiet --release -p uw_fuzz --bin fuzz_seeds -- "$seeds" "$PWD"

printf '%-18s %12s %10s %8s\n' target executions exec/s crashes > "$seeds/report"
status=0
for t in "${targets[@]}"; do
  mkdir -p "$dir/corpus/$t" "$dir/artifacts/$t"
  log="$seeds/$t.log"
  echo "== fuzzing $t for ${secs}s"
  rc=0
  # mcap 0.25 reserves up to 4 GiB for a string whose length field lies (binrw's Vec<u8>
  # read), freed at once and never touched: allowed here so the fuzzer gets past it; its RSS
  # under ASan levels off near 2.1 GB (allocator caches), not a leak
  malloc_mb=1024
  rss_mb=2048
  [[ $t == mcap ]] && malloc_mb=4200 && rss_mb=3072
  "${fuzz[@]}" run --fuzz-dir "$dir" --release --debug-assertions "$t" "$dir/corpus/$t" "$seeds/$t" -- \
    -max_total_time="$secs" -rss_limit_mb="$rss_mb" -malloc_limit_mb="$malloc_mb" -timeout=20 -max_len=262144 \
    -print_final_stats=1 >"$log" 2>&1 || rc=$?
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  crashes=$(find "$dir/artifacts/$t" -type f | wc -l)
  printf '%-18s %12s %10s %8s\n' "$t" "${execs:-0}" "${rate:-0}" "$crashes" >> "$seeds/report"
  if ((rc != 0)); then
    status=1
    echo "!! $t failed (exit $rc); the end of its log:"
    grep -v -e '^Output of' -e '^\s*\[' "$log" | cut -c1-300 | grep -E 'ERROR|panicked|SUMMARY|#[0-9]+ .* in (uw_|mcap|image|serde|cdr)|artifact' | head -40
  fi
done
cat "$seeds/report"
exit $status
