#!/usr/bin/env bash
# A hardware run: the XM430 driver, the camera (vision), reference, one controller per axis and
# the recorder, each its own process, on DDS over loopback, in real time. Records DIR/run.mcap,
# then writes DIR/metrics.json and figures from the bag alone. --emulated replaces the motors and
# the camera by the XM430 emulator on a pty coupled to a simulated plate (emulated_plant); the
# driver then speaks Protocol 2.0 to it as to a U2D2. Ctrl-C stops the driver first (torque off).
#
#   scripts/hw.sh [--scenario stabilize|circle|circle-slow] [--controller afl|aflnn]
#                 [--duration S] [--seed N] [--params FILE] [--out DIR] [--dry-run]
#                 [--port DEV] [--camera-device DEV] [--emulated [--profile ideal|hardware]]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() { sed -n '2,10p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "hw.sh: error: $*" >&2; exit 2; }

scenario=circle controller=aflnn duration="" seed=0 params="" out="" dry_run=0
port=/dev/ttyUSB0 camera_device=/dev/video0 emulated=0 profile="" port_given=0 camera_given=0
loop_nice="${BALLPLATE_LOOP_NICE:--10}"
while [ $# -gt 0 ]; do
  case "$1" in
    --scenario) scenario="${2:?--scenario needs a value}"; shift 2;;
    --controller) controller="${2:?--controller needs a value}"; shift 2;;
    --duration) duration="${2:?--duration needs a value}"; shift 2;;
    --seed) seed="${2:?--seed needs a value}"; shift 2;;
    --params) params="${2:?--params needs a file}"; shift 2;;
    --out) out="${2:?--out needs a directory}"; shift 2;;
    --port) port="${2:?--port needs a serial device}"; port_given=1; shift 2;;
    --camera-device) camera_device="${2:?--camera-device needs a V4L2 device}"; camera_given=1; shift 2;;
    --emulated) emulated=1; shift;;
    --profile) profile="${2:?--profile needs a value}"; shift 2;;
    --dry-run) dry_run=1; shift;;
    -h|--help) usage; exit 0;;
    *) usage >&2; die "unknown option '$1'";;
  esac
done
case "$scenario" in stabilize|circle|circle-slow) ;; *) die "unknown scenario '$scenario' (stabilize, circle, circle-slow)";; esac
case "$controller" in afl|aflnn) ;; *) die "unknown controller '$controller' (afl, aflnn)";; esac
[[ "$seed" =~ ^[0-9]+$ ]] || die "--seed must be a non-negative integer"
[ -z "$duration" ] || [[ "$duration" =~ ^[0-9]+([.][0-9]+)?$ ]] || die "--duration must be a number of seconds"
[ -z "$params" ] || [ -f "$params" ] || die "parameter file '$params' not found"
[ -n "$params" ] && params="$(cd "$(dirname "$params")" && pwd)/$(basename "$params")"
if [ "$emulated" = 1 ]; then
  case "${profile:-ideal}" in ideal) plant_set=paper;; hardware) plant_set=hardware;;
    *) die "unknown profile '$profile' (ideal, hardware)";; esac
  run_profile="emulated-${profile:-ideal}"
  [ "$port_given$camera_given" = 00 ] || echo "hw.sh: note: --emulated uses the emulator's pty and no camera; --port/--camera-device are ignored" >&2
else
  [ -z "$profile" ] || die "--profile chooses the simulated plate of --emulated; a hardware run has the real one"
  run_profile=hardware
fi

# Devices first: a missing U2D2 or camera is an error before anything starts.
if [ "$emulated" = 0 ] && [ "$dry_run" = 0 ]; then
  [ -e "$port" ] || die "serial port '$port' not found: is the U2D2 plugged in and powered? (ls -l /dev/ttyUSB* /dev/serial/by-id/); choose it with --port, or use --emulated"
  [ -c "$port" ] || die "'$port' is not a character device (a serial port)"
  [ -r "$port" ] && [ -w "$port" ] || die "no read/write permission on '$port': add yourself to group dialout (sudo usermod -aG dialout \$USER, log in again)"
  timer="/sys/bus/usb-serial/devices/$(basename "$(readlink -f "$port")")/latency_timer"
  if [ -r "$timer" ] && [ "$(cat "$timer")" -gt 1 ]; then
    echo "hw.sh: warning: the FTDI latency_timer of $port is $(cat "$timer") ms (it delays every reply); set it to 1: echo 1 | sudo tee $timer" >&2
  fi
  [[ "$camera_device" =~ ^[0-9]+$ ]] && camera_path="/dev/video$camera_device" || camera_path="$camera_device"
  [ -e "$camera_path" ] || die "camera device '$camera_path' not found: is the USB camera plugged in? (ls -l /dev/video*; v4l2-ctl --list-devices); choose it with --camera-device"
  [ -r "$camera_path" ] && [ -w "$camera_path" ] || die "no read/write permission on '$camera_path': add yourself to group video"
fi

"$repo/scripts/setup.sh"
# shellcheck disable=SC1091
source "$repo/scripts/env.sh"    # ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID unless set

if [ -z "$duration" ]; then
  duration="$("$BALLPLATE_PYTHON" -c "from ballplate_control.scenarios import get_scenario; print(get_scenario('$scenario').duration_s)")"
fi
[[ "$duration" == *.* ]] || duration="$duration.0"
out="${out:-$repo/out/hw-$scenario-$controller-$run_profile-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$out/logs"
out="$(cd "$out" && pwd)"
rm -f "$out/run.mcap" "$out/emulator_registers.json" "$out/metrics.json"

# node_cmd PKG EXE MODULE: the installed executable, or `python -m MODULE` while it has no entry point.
node_cmd() {
  if [ -x "$BALLPLATE_WS/install/$1/lib/$1/$2" ]; then bp_exe "$1" "$2"; else echo "$BALLPLATE_PYTHON -m $3"; fi
}
common=(-p use_sim_time:=false)
[ -n "$params" ] && common+=(--params-file "$params")
driver_yaml="$BALLPLATE_WS/install/ballplate_driver/share/ballplate_driver/config/driver.yaml"
driver_params=(-p use_sim_time:=false)
[ -f "$driver_yaml" ] && driver_params+=(--params-file "$driver_yaml")
[ -n "$params" ] && driver_params+=(--params-file "$params")    # the rig's calibration overrides it

if [ "$emulated" = 1 ]; then
  port="$out/ttyXM430"
  registers="$out/emulator_registers.json"
  # the plate and its motors (and the camera: ball/state) instead of the hardware
  front="plant|ballplate_driver|emulated_plant|ballplate_driver.emulated_plant|-p port_link:=$port -p register_report:=$registers -p profile:=$plant_set -p seed:=$seed"
else
  front="vision|ballplate_vision|vision|ballplate_vision.vision_node|-p input:=v4l2 -p device:=$camera_device"
fi
# name  package  executable  module  arguments...   (the driver starts last and stops first)
graph=(
  "recorder|ballplate_record|recorder|ballplate_record.recorder_node|-p output:=$out/run.mcap -p run_metadata:=[scenario=$scenario,controller=$controller,profile=$run_profile,seed=$seed]"
  "reference|ballplate_control|reference|ballplate_control.reference_node|-p scenario:=$scenario"
  "controller_x|ballplate_control|controller|ballplate_control.controller_node|-r __node:=controller_x -p axis:='x' -p mode:=$controller -p seed:=$seed"
  "controller_y|ballplate_control|controller|ballplate_control.controller_node|-r __node:=controller_y -p axis:='y' -p mode:=$controller -p seed:=$seed"
  "$front"
)
# A `-p port:=` on the command line applies to every node name, so a file's node-specific
# `ballplate_driver: port:` would beat it: the port goes in a file of its own, given last.
printf 'ballplate_driver:\n  ros__parameters:\n    port: "%s"\n' "$port" > "$out/driver_port.yaml"
# shellcheck disable=SC2206
driver_cmd=($(node_cmd ballplate_driver driver ballplate_driver.driver_node) --ros-args "${driver_params[@]}" --params-file "$out/driver_port.yaml")

if [ "$dry_run" = 1 ]; then
  for entry in "${graph[@]}"; do
    IFS='|' read -r name pkg exe module args <<<"$entry"
    echo "$(node_cmd "$pkg" "$exe" "$module") --ros-args ${common[*]} $args"
  done
  echo "${driver_cmd[*]}"
  exit 0
fi

echo "ballplate: hardware run$([ "$emulated" = 1 ] && echo " (emulated: XM430 emulator on a pty + simulated plate, profile ${profile:-ideal})")," \
     "$scenario / $controller, $duration s real-time, ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($BALLPLATE_ROS ROS), output in $out"

pids=() names=() driver_pid="" driver_clean=1 driver_stopped=0
alive() { kill -0 "$1" 2>/dev/null; }
wait_gone() {   # wait_gone PID TENTHS: 0 once PID has exited
  for _ in $(seq "$2"); do alive "$1" || return 0; sleep 0.1; done
  ! alive "$1"
}
# The driver turns torque off on SIGINT/SIGTERM; it must be stopped before anything it talks to.
stop_driver() {
  [ -n "$driver_pid" ] && [ "$driver_stopped" = 0 ] || return 0
  driver_stopped=1
  local log="$out/logs/driver.log" rc=0
  if alive "$driver_pid"; then
    kill -TERM -- "-$driver_pid" 2>/dev/null || true
    if ! wait_gone "$driver_pid" 50; then
      echo "hw.sh: the driver did not exit 5 s after SIGTERM; sending it again" >&2
      kill -TERM -- "-$driver_pid" 2>/dev/null || true
      if ! wait_gone "$driver_pid" 30; then
        echo "hw.sh: error: the driver ignored SIGTERM twice; killing it. Torque off is NOT confirmed:" \
             "the motors' Bus Watchdog stops them within 100 ms but leaves torque enabled; switch the motor supply off." >&2
        kill -KILL -- "-$driver_pid" 2>/dev/null || true
        driver_clean=0
      fi
    fi
  fi
  wait "$driver_pid" 2>/dev/null && rc=0 || rc=$?
  if grep -q 'torque off incomplete' "$log" 2>/dev/null; then
    echo "hw.sh: error: the driver could not turn torque off on every motor:" >&2
    grep 'torque off incomplete' "$log" | tail -n 1 >&2
    driver_clean=0
  elif [ "$driver_clean" = 1 ] && ! grep -q 'torque off' "$log" 2>/dev/null; then
    echo "hw.sh: error: the driver exited (code $rc) without reporting 'torque off': see $log" >&2
    driver_clean=0
  elif [ "$driver_clean" = 1 ] && [ "$rc" != 0 ]; then
    echo "hw.sh: warning: the driver exited with code $rc (torque off was reported): see $log" >&2
  fi
}
stop_rest() {
  for i in "${!pids[@]}"; do kill -TERM -- "-${pids[$i]}" 2>/dev/null || true; done
  for _ in $(seq 50); do
    local any=0; for p in "${pids[@]}"; do alive "$p" && any=1; done
    [ "$any" = 0 ] && break; sleep 0.1
  done
  for i in "${!pids[@]}"; do
    if alive "${pids[$i]}"; then
      echo "hw.sh: ${names[$i]} ignored SIGTERM; killing it" >&2
      kill -KILL -- "-${pids[$i]}" 2>/dev/null || true
    fi
  done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  pids=() names=()
}
cleanup() {
  local code=$?
  trap - INT TERM EXIT
  stop_driver
  stop_rest
  exit "$code"
}
trap cleanup EXIT
trap 'echo "hw.sh: interrupted" >&2; exit 130' INT TERM

# The control loop (driver, camera or emulated plant, controllers) runs at a raised priority where
# that is allowed (root or CAP_SYS_NICE): a stall of a few hundred ms lets the ball roll off.
loop_nodes=" recorder reference controller_x controller_y vision plant "
if nice -n "$loop_nice" true 2>/dev/null; then prio=(nice -n "$loop_nice"); else
  prio=(); echo "hw.sh: note: no permission to raise the control loop's priority (nice $loop_nice): running at normal priority" >&2; fi
start() {   # start NAME CMD...: its own process group (setsid), its own log
  local name="$1"; shift
  [[ "$loop_nodes" == *" $name "* ]] && set -- "${prio[@]}" "$@"
  setsid "$@" >"$out/logs/$name.log" 2>&1 &
  pids+=($!) names+=("$name")
}
for entry in "${graph[@]}"; do
  IFS='|' read -r name pkg exe module args <<<"$entry"
  # shellcheck disable=SC2206
  start "$name" $(node_cmd "$pkg" "$exe" "$module") --ros-args "${common[@]}" ${args}
done

failed() {   # failed NAME TEXT: report with the tail of the node's log, exit 1 (cleanup stops the rest)
  echo "hw.sh: error: $2 (see $out/logs/$1.log):" >&2
  tail -n 5 "$out/logs/$1.log" >&2 || true
  exit 1
}
if [ "$emulated" = 1 ]; then
  plant_pid="${pids[-1]}"
  for _ in $(seq 300); do [ -L "$port" ] && break; alive "$plant_pid" || break; sleep 0.1; done
  [ -L "$port" ] || failed plant "the emulated plant did not open its pty $port"
fi

setsid "${prio[@]}" "${driver_cmd[@]}" >"$out/logs/driver.log" 2>&1 &
driver_pid=$!
for _ in $(seq 300); do
  grep -q -- '-> running' "$out/logs/driver.log" 2>/dev/null && break
  alive "$driver_pid" || break
  sleep 0.1
done
if ! grep -q -- '-> running' "$out/logs/driver.log" 2>/dev/null; then
  alive "$driver_pid" && why="the driver did not bring the motors up in 30 s" || why="the driver exited during start-up"
  grep -E 'start-up failed|error|Error' "$out/logs/driver.log" | tail -n 3 >&2 || true
  failed driver "$why"
fi
echo "hw.sh: $(grep -m1 -- '-> running' "$out/logs/driver.log" | sed 's/^.*\]: //')"
if [ "$emulated" = 1 ]; then   # the emulated hand lets go of the ball once the loop has been up a moment
  for _ in $(seq 300); do grep -q 'ball released' "$out/logs/plant.log" && break; alive "$plant_pid" || break; sleep 0.1; done
  grep -q 'ball released' "$out/logs/plant.log" || failed plant "the emulated plant did not release the ball"
  echo "hw.sh: ball released"
fi
echo "hw.sh: running for $duration s (Ctrl-C stops)"

# The run: the driver's loop paces everything; watch that every process stays up.
status=0
end=$(( $(date +%s%N) + $(awk -v d="$duration" 'BEGIN { printf "%.0f", d * 1e9 }') ))
declare -A reported=()
while [ "$(date +%s%N)" -lt "$end" ]; do
  if ! alive "$driver_pid"; then
    wait "$driver_pid" 2>/dev/null && rc=0 || rc=$?
    driver_stopped=1
    echo "hw.sh: error: the driver exited during the run (code $rc): see $out/logs/driver.log" >&2
    tail -n 5 "$out/logs/driver.log" >&2 || true
    status=1; break
  fi
  for i in "${!pids[@]}"; do
    if ! alive "${pids[$i]}" && [ -z "${reported[$i]:-}" ]; then
      wait "${pids[$i]}" 2>/dev/null && rc=0 || rc=$?
      echo "hw.sh: error: ${names[$i]} exited early (code $rc): see $out/logs/${names[$i]}.log" >&2
      reported[$i]=1; status=1
    fi
  done
  sleep 0.2
done

stop_driver
[ "$driver_clean" = 1 ] || status=1
stop_rest                       # the recorder finishes run.mcap on SIGTERM; the plant writes its registers

if [ "$emulated" = 1 ]; then
  if [ -s "$registers" ]; then
    "$BALLPLATE_PYTHON" - "$registers" <<'EOF' || status=1
import json, sys
r = json.load(open(sys.argv[1]))
motors = ', '.join(f'ID {i} torque_enable={m["torque_enable"]} goal_current={m["goal_current"]}'
                   for i, m in r['motors'].items())
print(f'emulated motors at exit: {motors}' + ('' if r['torque_off'] else '  <-- NOT torque-off'))
print(f'emulation: {r["stalls_over_20ms"]} stalls > 20 ms (plant time dropped {r["dropped_s"]:.3f} s), '
      f'longest gap {r["max_gap_ms"]:.1f} ms, '
      f'{r["bus_packets_in"]} packets, {r["bus_crc_errors_in"]} CRC errors')
if r['error']:
    print(f'hw.sh: error: the plant emulation failed: {r["error"]}', file=sys.stderr)
if not r['torque_off']:
    print('hw.sh: error: the emulated motors were left torque-on', file=sys.stderr)
if not r['ball_on_plate']:
    print(f'hw.sh: error: the ball left the plate at plant t = {r["fell_off_at_s"]:.2f} s', file=sys.stderr)
sys.exit(0 if r['torque_off'] and not r['error'] and r['ball_on_plate'] else 1)
EOF
  else
    echo "hw.sh: error: the emulated plant wrote no register report ($registers): see $out/logs/plant.log" >&2
    status=1
  fi
fi

bp_analyze_run hw.sh "$out" "$scenario" || exit 1
"$BALLPLATE_PYTHON" - "$out" <<'EOF'
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
try:   # the driver's last bus diagnostics, from the bag
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    last = None
    with open(out / 'run.mcap', 'rb') as stream:
        for _, channel, _, msg in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=['/diagnostics']):
            for s in msg.status:
                if s.name == 'ballplate_driver: bus':
                    last = {kv.key: kv.value for kv in s.values}
    if last:
        print('driver:  ' + ', '.join(f'{k} = {last[k]}' for k in ('cycles', 'round_trip_p50_ms', 'round_trip_p99_ms',
              'cycle_cost_p99_ms', 'bus_errors', 'stale_cycles', 'watchdog_trips') if k in last))
except Exception as exc:  # a summary line is not worth failing the run for
    print(f'driver:  (diagnostics not read: {exc})')
EOF
bp_print_outputs "$out"
exit "$status"
