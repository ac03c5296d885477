#!/usr/bin/env bash
# Starts the uwrecon node suite (enhance_node, keyframe_node, nerf_node), and bag_play for a
# replay, with one params file; prefixes every log line with the node's name; stops everything on
# Ctrl-C (SIGINT) or SIGTERM, waiting for nerf_node's final checkpoint.
#
#   launch_scripts/uwrecon_launch.sh [options] [--ros-args ARGS for every node]
#
# Options:
#   --bag BAG           also replay BAG with bag_play (recorded timing)
#   --rate R            bag_play speed factor (default 1)
#   --params FILE       a params file with sections for any of the nodes (enhance_node:,
#                       keyframe_node:, nerf_node:, /**:), applied over the documented defaults in
#                       launch_scripts/params/*.yaml
#   --namespace NS      run the suite in namespace NS (e.g. /rov1)
#   --bin DIR           folder of the node binaries (default: $UWRECON_BIN, else
#                       ${CARGO_TARGET_DIR:-target}/release; build them with
#                       `cargo build --release --workspace --bins`)
#   --stop-after-bag S  stop the suite S seconds after bag_play has finished (default: run until
#                       Ctrl-C)
#   -h, --help          this text
#
# The ROS domain comes from ROS_DOMAIN_ID. Logs go to stdout as "[node] line".
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)

bag="" rate=1 params="" ns="" bin="${UWRECON_BIN:-}" stop_after=""
extra=()
usage() { sed -n '2,/^set /p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'; }
while (($#)); do
  case "$1" in
    --bag) bag=${2:?--bag needs a file}; shift 2 ;;
    --rate) rate=${2:?--rate needs a value}; shift 2 ;;
    --params) params=${2:?--params needs a file}; shift 2 ;;
    --namespace) ns=${2:?--namespace needs a name}; shift 2 ;;
    --bin) bin=${2:?--bin needs a folder}; shift 2 ;;
    --stop-after-bag) stop_after=${2:?--stop-after-bag needs seconds}; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    --ros-args) extra=("$@"); break ;;
    --) shift; extra=(--ros-args "$@"); break ;;
    *) echo "uwrecon_launch: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [[ -z "$bin" ]]; then
  target=${CARGO_TARGET_DIR:-$root/target}
  bin=$target/release
fi
for exe in enhance_node keyframe_node nerf_node bag_play; do
  [[ -x "$bin/$exe" ]] || { echo "uwrecon_launch: $bin/$exe not found: cargo build --release --workspace --bins, or --bin DIR" >&2; exit 2; }
done
[[ -z "$bag" || -f "$bag" ]] || { echo "uwrecon_launch: no bag $bag" >&2; exit 2; }
[[ -z "$params" || -f "$params" ]] || { echo "uwrecon_launch: no params file $params" >&2; exit 2; }

common=()
[[ -n "$ns" ]] && common+=(-r "__ns:=$ns")
pids=() names=()
start() { # start NAME DEFAULT_PARAMS ARGS... : one node, its output prefixed with [NAME]
  local name=$1 defaults=$2; shift 2
  local ros=(--ros-args "${common[@]}")
  [[ -n "$defaults" ]] && ros+=(--params-file "$defaults")
  [[ -n "$params" ]] && ros+=(--params-file "$params")
  ros+=("${extra[@]}")
  "$bin/$name" "$@" "${ros[@]}" > >(sed -u "s/^/[$name] /") 2>&1 &
  pids+=($!) names+=("$name")
  echo "[launch] started $name (pid $!)"
}
failed=0
stop_all() {
  trap '' INT TERM
  echo "[launch] stopping ${names[*]}"
  [[ -n "${play_pid:-}" ]] && kill -TERM "$play_pid" 2>/dev/null
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null; done
  local rc=$failed
  for i in "${!pids[@]}"; do
    wait "${pids[$i]}"; local s=$?
    # 143/130: ended by the signal we sent; anything else non-zero is a failure
    if ((s != 0 && s != 143 && s != 130)); then echo "[launch] ${names[$i]} exited with $s"; rc=1; fi
  done
  echo "[launch] all stopped"
  exit $rc
}
trap stop_all INT TERM

start enhance_node "$here/params/enhance.yaml"
start keyframe_node "$here/params/keyframe.yaml"
start nerf_node "$here/params/nerf.yaml"
play_pid=""
if [[ -n "$bag" ]]; then
  # bag_play takes no params file; with a namespace, the bag's topics are played inside it
  play=("$bin/bag_play" "$bag" --rate "$rate" --delay 2)
  [[ -n "$ns" ]] && play+=(--topic-prefix "$ns")
  "${play[@]}" --ros-args "${common[@]}" > >(sed -u "s/^/[bag_play] /") 2>&1 &
  play_pid=$!
  echo "[launch] started bag_play $bag (pid $play_pid)"
fi

while true; do
  for i in "${!pids[@]}"; do
    if ! kill -0 "${pids[$i]}" 2>/dev/null; then
      wait "${pids[$i]}"; s=$?
      echo "[launch] ${names[$i]} exited with $s: stopping the suite"
      failed=1
      unset 'pids[i]' 'names[i]'
      stop_all
    fi
  done
  if [[ -n "$play_pid" ]] && ! kill -0 "$play_pid" 2>/dev/null; then
    wait "$play_pid"; echo "[launch] bag_play finished ($?)"
    play_pid=""
    if [[ -n "$stop_after" ]]; then
      sleep "$stop_after" & wait $!
      stop_all
    fi
  fi
  sleep 0.5 & wait $!
done
