#!/usr/bin/env bash
# A hardware run: the XM430 driver, the camera (vision), reference, one controller per axis and
# the recorder, each its own process, on DDS over loopback, in real time. Records DIR/run.mcap,
# then writes DIR/metrics.json and figures from the bag alone. --emulated replaces the motors and
# the camera by the XM430 emulator on a pty coupled to a simulated plate (emulated_plant); the
# driver then speaks Protocol 2.0 to it as to a U2D2. Any node ending early, or Ctrl-C, ends the run:
# the driver first (torque off, read back), then the rest; the bag is still analysed (docs/graph.md).
#
#   scripts/hw.sh [--scenario stabilize|circle|circle-slow] [--controller afl|aflnn]
#                 [--duration S] [--seed N] [--params FILE] [--out DIR] [--dry-run]
#                 [--port DEV] [--camera-device DEV] [--emulated [--profile ideal|hardware]]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() { sed -n '2,11p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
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
source "$repo/scripts/env.sh"            # loopback DDS, a ROS_DOMAIN_ID held for this run
# shellcheck disable=SC1091
source "$repo/scripts/lib/supervise.sh"
bp_script=hw.sh
bp_check_params "$params"

if [ -z "$duration" ]; then
  duration="$("$BALLPLATE_PYTHON" -c "from ballplate_common.scenarios import get_scenario; print(get_scenario('$scenario').duration_s)")"
fi
[[ "$duration" == *.* ]] || duration="$duration.0"
out="${out:-$repo/out/hw-$scenario-$controller-$run_profile-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$out/logs"
out="$(cd "$out" && pwd)" bp_out="$out"
rm -f "$out/run.mcap" "$out/emulator_registers.json" "$out/metrics.json" "$out/logs/pids" "$out/logs/torque_off.log"

# node_cmd PKG EXE MODULE: the installed executable, or `python -m MODULE` while it has no entry point.
node_cmd() {
  if [ -x "$BALLPLATE_WS/install/$1/lib/$1/$2" ]; then bp_exe "$1" "$2"; else echo "$BALLPLATE_PYTHON -m $3"; fi
}
common=(-p use_sim_time:=false)
[ -n "$params" ] && common+=(--params-file "$params")
# The driver's parameter files (the torque_off tool reads the same ones). A `-p port:=` on the
# command line applies to every node name, so a file's node-specific `ballplate_driver: port:`
# would beat it: the port goes in a file of its own, given last.
driver_yaml="$BALLPLATE_WS/install/ballplate_driver/share/ballplate_driver/config/driver.yaml"
driver_files=()
[ -f "$driver_yaml" ] && driver_files+=(--params-file "$driver_yaml")
[ -n "$params" ] && driver_files+=(--params-file "$params")    # the rig's calibration overrides it

if [ "$emulated" = 1 ]; then
  port="$out/ttyXM430"
  registers="$out/emulator_registers.json"
  # the plate and its motors (and the camera: ball/state) instead of the hardware
  front="emulated_plant|ballplate_bringup|emulated_plant|ballplate_bringup.emulated_plant|-p port_link:=$port -p register_report:=$registers -p profile:=$plant_set -p seed:=$seed"
else
  front="vision|ballplate_vision|vision|ballplate_vision.vision_node|-p input:=v4l2 -p device:=$camera_device"
fi
# name (= node name)  package  executable  module  arguments...   (the driver starts last, stops first)
graph=(
  "recorder|ballplate_record|recorder|ballplate_record.recorder_node|-p output:=$out/run.mcap -p run_metadata:=[scenario=$scenario,controller=$controller,profile=$run_profile,seed=$seed]"
  "reference|ballplate_control|reference|ballplate_control.reference_node|-p scenario:=$scenario"
  "controller_x|ballplate_control|controller|ballplate_control.controller_node|-r __node:=controller_x -p axis:='x' -p mode:=$controller -p seed:=$seed"
  "controller_y|ballplate_control|controller|ballplate_control.controller_node|-r __node:=controller_y -p axis:='y' -p mode:=$controller -p seed:=$seed"
  "$front"
)
graph[0]+="$(bp_expected_nodes recorder reference controller_x controller_y "${front%%|*}" ballplate_driver)"
printf 'ballplate_driver:\n  ros__parameters:\n    port: "%s"\n' "$port" > "$out/driver_port.yaml"
# The emulator shares a process with the plate simulation and stalls up to ~70 ms on a loaded
# machine: a U2D2's 4 ms reply allowance and 3 errors would end the run in standby (torque off).
[ "$emulated" = 0 ] || printf '    usb_latency_ms: 16.0\n    max_consecutive_errors: 10\n' >> "$out/driver_port.yaml"
driver_files+=(--params-file "$out/driver_port.yaml")
# shellcheck disable=SC2207
driver_cmd=($(node_cmd ballplate_driver driver ballplate_driver.driver_node) --ros-args -p use_sim_time:=false "${driver_files[@]}")

if [ "$dry_run" = 1 ]; then
  for entry in "${graph[@]}"; do
    IFS='|' read -r name pkg exe module args <<<"$entry"
    echo "$(node_cmd "$pkg" "$exe" "$module") --ros-args ${common[*]} $args"
  done
  echo "${driver_cmd[*]}"
  exit 0
fi
bp_check_domain
echo "ballplate: hardware run$([ "$emulated" = 1 ] && echo " (emulated: XM430 emulator on a pty + simulated plate, profile ${profile:-ideal})")," \
     "$scenario / $controller, $duration s real-time, ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($BALLPLATE_ROS ROS), output in $out"

# Torque off is proven by a read-back: the driver's own exit line (`torque off confirmed:`; exit
# 0, or 1 for another failure), else the one-shot tool on the same parameter files (the emulated
# plant is still up for it), else a loud error. A missing tool counts as not confirmed.
# shellcheck disable=SC2206
torque_tool=(${BALLPLATE_TORQUE_OFF_CMD:-$BALLPLATE_PYTHON -m ballplate_driver.torque_off})
torque_tool_present() {
  [ -n "${BALLPLATE_TORQUE_OFF_CMD:-}" ] || \
    "$BALLPLATE_PYTHON" -c 'import importlib.util as u, sys; sys.exit(u.find_spec("ballplate_driver.torque_off") is None)' 2>/dev/null
}
confirm_torque_off() {
  local -; set +e                 # the end of a run must not stop half-way
  local log="$out/logs/driver.log" rc="${bp_rc[driver]:-?}" line why tool_rc=127
  line="$(grep -o 'torque off \(NOT \)\?confirmed:.*' "$log" 2>/dev/null | tail -n 1 || true)"
  if [[ "$rc" == [01] && "$line" == "torque off confirmed:"* ]]; then
    echo "hw.sh: driver: $line"
    [ "$rc" = 0 ] || [ -n "${bp_named[driver]:-}" ] || bp_died driver "exited with code 1 (torque off confirmed)"
    return 0
  fi
  if [ "$rc" = 2 ]; then          # the contract: bad configuration, refused before the bus was touched
    bp_causes+=("the driver refused its configuration (code 2) before touching the bus")
    return 0
  fi
  why="${line:-the driver ended with $(bp_status_text "$rc") and no 'torque off confirmed:' line}"
  bp_say "error: torque off not confirmed by the driver ($why); running the torque_off tool"
  bp_causes+=("torque off not confirmed by the driver")
  if torque_tool_present; then
    timeout -k 2 20 "${torque_tool[@]}" "${driver_files[@]}" >"$out/logs/torque_off.log" 2>&1 && tool_rc=0 || tool_rc=$?
    line="$(grep -o 'torque off \(NOT \)\?confirmed:.*' "$out/logs/torque_off.log" | tail -n 1 || true)"
  else
    line="the torque_off tool (ballplate_driver.torque_off) is not installed"
  fi
  if [[ "$tool_rc" = 0 && "$line" == "torque off confirmed:"* ]]; then
    echo "hw.sh: torque_off: $line"
    return 0
  fi
  bp_say "error: motors may still be energised: ${line:-the torque_off tool ended with $(bp_status_text "$tool_rc")}" \
         "(see $out/logs/torque_off.log); their Bus Watchdog stops the motion but leaves torque enabled: switch the motor supply off"
  bp_causes+=("motors may still be energised")
}

# The one end of every run (normal, a node lost, Ctrl-C, a start-up failure): the driver first,
# its torque off confirmed, then the rest (the recorder finishes run.mcap, the plant writes its
# registers), the register check, the bag.
driver_started=0 running=0
finish() {
  local -; set +e                 # the end of a run must not stop half-way
  trap - EXIT
  bp_stop driver
  [ "$driver_started" = 0 ] || confirm_torque_off
  bp_stop
  bp_check_exits driver
  if [ "$emulated" = 1 ] && [ -s "$registers" ]; then
    while IFS= read -r line; do
      case "$line" in FAIL:*) bp_say "error: ${line#FAIL: }"; bp_causes+=("${line#FAIL: }");; *) echo "$line";; esac
    done < <(bp_runcheck registers "$registers" || true)
  elif [ "$emulated" = 1 ]; then
    bp_causes+=("the emulated plant wrote no register report (see $out/logs/emulated_plant.log)")
  fi
  [ "$running" = 0 ] || [ ! -s "$out/run.mcap" ] || bp_runcheck driver-diag "$out/run.mcap"
  bp_conclude "$scenario" "$running"
}
start_step() {   # start_step WHAT SECONDS CMD...: wait for a start-up step; a failure ends the run
  local what="$1" secs="$2"; shift 2
  bp_wait_until "$secs" "$@" && return 0
  if [ -z "$bp_interrupted" ] && [ "$bp_end" != died ]; then bp_say "error: $what in $secs s"; bp_causes+=("$what in $secs s"); fi
  finish
}
bp_traps
trap finish EXIT

# The control loop (driver, camera or emulated plant, controllers) runs at a raised priority where
# that is allowed (root or CAP_SYS_NICE): a stall of a few hundred ms lets the ball roll off.
if nice -n "$loop_nice" true 2>/dev/null; then prio=(nice -n "$loop_nice"); else
  prio=(); echo "hw.sh: note: no permission to raise the control loop's priority (nice $loop_nice): running at normal priority" >&2; fi
for entry in "${graph[@]}"; do
  IFS='|' read -r name pkg exe module args <<<"$entry"
  # shellcheck disable=SC2046,SC2086
  bp_start "$name" "${prio[@]}" $(node_cmd "$pkg" "$exe" "$module") --ros-args "${common[@]}" ${args}
done
[ "$emulated" = 0 ] || start_step "the emulated plant did not open its pty $port" 30 test -L "$port"
bp_start driver "${prio[@]}" "${driver_cmd[@]}"
driver_started=1
start_step "the driver did not bring the motors up" 30 grep -q -- '-> running' "$out/logs/driver.log"
echo "hw.sh: $(grep -m1 -- '-> running' "$out/logs/driver.log" | sed 's/^.*\]: //')"
if [ "$emulated" = 1 ]; then   # the emulated hand lets go of the ball once the loop has been up a moment
  start_step "the emulated plant did not release the ball" 30 grep -q 'ball released' "$out/logs/emulated_plant.log"
  echo "hw.sh: ball released"
fi
running=1
echo "hw.sh: running for $duration s (Ctrl-C stops)"
# The driver's loop paces everything; the first node to end (or Ctrl-C) ends the run.
bp_watch "" "$duration"
finish
