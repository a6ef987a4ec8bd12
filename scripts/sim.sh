#!/usr/bin/env bash
# A simulated run of the whole node graph: simulator, reference, one controller per axis and the
# recorder, each its own process, on DDS over loopback. Records DIR/run.mcap, then writes
# DIR/metrics.json and figures from the bag alone. A node that ends early, a truncated bag or
# one with another graph's nodes fails the run (exit 1, the cause named; docs/graph.md).
#
#   scripts/sim.sh [--scenario stabilize|circle|circle-slow|figure8|square|wander|excite] [--controller afl|aflnn|adaptive]
#                  [--duration S] [--realtime] [--profile ideal|hardware] [--seed N]
#                  [--plant-params FILE] [--design-params FILE]
#                  [--params FILE] [--out DIR] [--dry-run]
#                  [--camera|--camera-open-loop [--camera-config FILE] [--record-images]]
#                  [--view|--view-steer]
#                  [trajectory options of the scenario: stabilize --target X Y --transition S;
#                   circle, circle-slow --radius M --omega RAD_S; figure8 --size M --omega RAD_S;
#                   square --side M --period S; wander, excite --path-seed N --amplitude M --bandwidth HZ]
#
# The trajectory options go to the reference node as its parameters; another scenario's option or
# a path that leaves the plate is an error before anything starts (exit 2; docs/graph.md).
#
# --camera: the simulator renders the virtual camera (camera/image_raw, camera_info at 120 Hz) and
# the vision node provides ball/state; the simulator's truth goes to ground_truth/ball/state.
# The frames themselves (27.7 MB/s raw, 17-21 MB/s with the recorder's zstd level 1) are recorded
# only with --record-images, every one counted (docs/recording.md, "Images").
# --camera-open-loop: the same camera and vision node, but the loop runs on the simulator's
# ball/state and the estimates go to vision/ball/state (recorded): the tracker judged against the
# truth without steering it (in lockstep the simulator still waits for each period's estimate, so
# the vision node keeps up; in real time nothing waits for it).
# --plant-params FILE: the simulated plate's parameters from a plant YAML (the runner's format, e.g.
# what scripts/identify.sh wrote) over the --profile's; --design-params FILE: the controllers'
# design model from one (default: the paper's). Both checked before anything starts.
# --view: the viewer serves the run live to Foxglove (ws://127.0.0.1:8765, printed once it listens;
# docs/viewer.md); --view-steer: the same, and its clients may publish goals on reference/goal and
# set the reference's trajectory parameters.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
for arg; do case "$arg" in -h|--help) sed -n '2,33p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0;; esac; done

"$repo/scripts/setup.sh"
# shellcheck disable=SC1091
source "$repo/scripts/env.sh"            # loopback DDS, a ROS_DOMAIN_ID held for this run
# shellcheck disable=SC1091
source "$repo/scripts/lib/supervise.sh"
bp_script=sim.sh
# The options, checked, and the graph they choose, from its one description
# (ballplate_bringup.graphs: the nodes and their parameters, what the simulator waits for before
# it starts, the recorder's topics, start gate and census). The simulator starts last: its end
# is the run's end.
bp_graph sim "$@"
if [ "$run_dry_run" = 1 ]; then bp_dry_run; exit 0; fi  # before anything is removed: a dry run keeps a run that is there
rm -f "$bp_out/run.mcap" "$bp_out/logs/pids"
bp_check_domain
echo "ballplate: $run_title, ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($BALLPLATE_ROS ROS), output in $bp_out"

bp_traps
trap 'bp_stop' EXIT                 # whatever ends the script, no node outlives it
for name in "${bp_nodes[@]}"; do bp_start_node "$name"; done
bp_viewer_url "$run_lead"

# The simulator paces the run; any other node ending first stops it (bp_watch names it).
bp_watch "$run_lead" ""
if [ "$bp_end" = lead ] && [ "${bp_rc[$run_lead]}" != 0 ]; then
  bp_died "$run_lead" "stopped with $(bp_status_text "${bp_rc[$run_lead]}")"
  grep -E 'ERROR|error|fatal' "$bp_out/logs/$run_lead.log" | tail -n 5 >&2 || true
fi
# A moment for the recorder to write what it has received (the final samples), then the rest
# stop (the recorder finishes run.mcap on SIGTERM) before the bag is analysed.
[ "$bp_end" != lead ] || sleep "${BALLPLATE_RECORDER_DRAIN_S:-0.5}"
# shellcheck disable=SC2119
bp_stop
bp_check_exits
bp_conclude "$run_scenario" 1
