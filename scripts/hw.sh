#!/usr/bin/env bash
# A hardware run: the XM430 driver, the camera (vision), reference, one controller per axis and
# the recorder, each its own process, on DDS over loopback, in real time. Records DIR/run.mcap,
# then writes DIR/metrics.json and figures from the bag alone. --emulated replaces the motors and
# the camera by the XM430 emulator on a pty coupled to a simulated plate (emulated_plant); the
# driver then speaks Protocol 2.0 to it as to a U2D2. Any node ending early, or Ctrl-C, ends the run:
# the driver first (torque off, read back), then the rest; the bag is still analysed (docs/graph.md).
#
#   scripts/hw.sh [--scenario stabilize|circle|circle-slow|figure8|square|wander|excite] [--controller afl|aflnn]
#                 [--duration S] [--seed N] [--params FILE] [--out DIR] [--dry-run]
#                 [--port DEV] [--camera-device DEV] [--emulated [--profile ideal|hardware] [--plant-params FILE]]
#                 [--design-params FILE: the controllers' design model, e.g. scripts/identify.sh's plant.yaml]
#                 [--view|--view-steer: the viewer, as sim.sh's (docs/viewer.md)]
#                 [trajectory options of the scenario, as sim.sh's: --target X Y --transition S,
#                  --radius M --omega RAD_S, --size M --omega RAD_S, --side M --period S,
#                  --path-seed N --amplitude M --bandwidth HZ]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
for arg; do case "$arg" in -h|--help) sed -n '2,16p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0;; esac; done
loop_nice="${BALLPLATE_LOOP_NICE:--10}"

"$repo/scripts/setup.sh"
# shellcheck disable=SC1091
source "$repo/scripts/env.sh"            # loopback DDS, a ROS_DOMAIN_ID held for this run
# shellcheck disable=SC1091
source "$repo/scripts/lib/supervise.sh"
bp_script=hw.sh
# The options, checked (the devices too: a missing U2D2 or camera is an error before anything
# starts), and the graph they choose, from its one description (ballplate_bringup.graphs). The
# driver starts last and stops first; its parameter files are run_driver_files.
bp_graph hw "$@"
out="$bp_out"
if [ "$run_dry_run" = 1 ]; then bp_dry_run; exit 0; fi  # before anything is removed: a dry run keeps a run that is there
rm -f "$out/run.mcap" "$run_registers" "$out/metrics.json" "$out/logs/pids" "$out/logs/torque_off.log"
bp_check_domain
echo "ballplate: $run_title, ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($BALLPLATE_ROS ROS), output in $out"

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
    timeout -k 2 20 "${torque_tool[@]}" "${run_driver_files[@]}" >"$out/logs/torque_off.log" 2>&1 && tool_rc=0 || tool_rc=$?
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
  if [ "$run_emulated" = 1 ] && [ -s "$run_registers" ]; then
    while IFS= read -r line; do
      case "$line" in FAIL:*) bp_say "error: ${line#FAIL: }"; bp_causes+=("${line#FAIL: }");; *) echo "$line";; esac
    done < <(bp_runcheck registers "$run_registers" || true)
  elif [ "$run_emulated" = 1 ]; then
    bp_causes+=("the emulated plant wrote no register report (see $out/logs/emulated_plant.log)")
  fi
  [ "$running" = 0 ] || [ ! -s "$out/run.mcap" ] || bp_runcheck driver-diag "$out/run.mcap"
  bp_conclude "$run_scenario" "$running"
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
# (the viewer, in the recorder's process, idle-schedules its own thread whatever the process's priority)
for name in "${bp_nodes[@]}"; do
  case "$name" in driver) ;; *) bp_start_node "$name" "${prio[@]}";; esac
done
[ "$run_emulated" = 0 ] || start_step "the emulated plant did not open its pty $run_port" 30 test -L "$run_port"
bp_start_node driver "${prio[@]}"
driver_started=1
start_step "the driver did not bring the motors up" 30 grep -q -- '-> running' "$out/logs/driver.log"
echo "hw.sh: $(grep -m1 -- '-> running' "$out/logs/driver.log" | sed 's/^.*\]: //')"
if [ "$run_emulated" = 1 ]; then   # the emulated hand lets go of the ball once the loop has been up a moment
  start_step "the emulated plant did not release the ball" 30 grep -q 'ball released' "$out/logs/emulated_plant.log"
  echo "hw.sh: ball released"
fi
running=1
bp_viewer_url driver
echo "hw.sh: running for $run_duration s (Ctrl-C stops)"
# The driver's loop paces everything; the first node to end (or Ctrl-C) ends the run.
bp_watch "$run_lead" "$run_duration"
finish
