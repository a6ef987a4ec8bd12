#!/usr/bin/env bash
# A simulated run of the whole node graph: simulator, reference, one controller per axis and the
# recorder, each its own process, on DDS over loopback. Records DIR/run.mcap, then writes
# DIR/metrics.json and figures from the bag alone. A node that ends early, a truncated bag or
# one with another graph's nodes fails the run (exit 1, the cause named; docs/graph.md).
#
#   scripts/sim.sh [--scenario stabilize|circle|circle-slow] [--controller afl|aflnn]
#                  [--duration S] [--realtime] [--profile ideal|hardware] [--seed N]
#                  [--params FILE] [--out DIR] [--dry-run]
#                  [--camera|--camera-open-loop [--camera-config FILE] [--record-images]]
#
# --camera: the simulator renders the virtual camera (camera/image_raw, camera_info at 120 Hz) and
# the vision node provides ball/state; the simulator's truth goes to ground_truth/ball/state.
# The frames themselves (27.7 MB/s raw, 17-21 MB/s with the recorder's zstd level 1) are recorded
# only with --record-images, every one counted (docs/recording.md, "Images").
# --camera-open-loop: the same camera and vision node, but the loop runs on the simulator's
# ball/state and the estimates go to vision/ball/state (recorded): the tracker judged against the
# truth without steering it (in lockstep the simulator still waits for each period's estimate, so
# the vision node keeps up; in real time nothing waits for it).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() { sed -n '2,18p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "sim.sh: error: $*" >&2; exit 2; }

scenario=circle controller=aflnn duration="" realtime=0 profile=ideal seed=0 params="" out="" dry_run=0
camera=0 open_loop=0 camera_config="" record_images=0
while [ $# -gt 0 ]; do
  case "$1" in
    --scenario) scenario="${2:?--scenario needs a value}"; shift 2;;
    --controller) controller="${2:?--controller needs a value}"; shift 2;;
    --duration) duration="${2:?--duration needs a value}"; shift 2;;
    --realtime) realtime=1; shift;;
    --profile) profile="${2:?--profile needs a value}"; shift 2;;
    --seed) seed="${2:?--seed needs a value}"; shift 2;;
    --params) params="${2:?--params needs a file}"; shift 2;;
    --out) out="${2:?--out needs a directory}"; shift 2;;
    --dry-run) dry_run=1; shift;;
    --camera) camera=1; shift;;
    --camera-open-loop) camera=1; open_loop=1; shift;;
    --camera-config) camera_config="${2:?--camera-config needs a file}"; shift 2;;
    --record-images) record_images=1; shift;;
    -h|--help) usage; exit 0;;
    *) usage >&2; die "unknown option '$1'";;
  esac
done
case "$scenario" in stabilize|circle|circle-slow) ;; *) die "unknown scenario '$scenario' (stabilize, circle, circle-slow)";; esac
case "$controller" in afl|aflnn) ;; *) die "unknown controller '$controller' (afl, aflnn)";; esac
case "$profile" in ideal) plant_set=paper;; hardware) plant_set=hardware;; *) die "unknown profile '$profile' (ideal, hardware)";; esac
[[ "$seed" =~ ^[0-9]+$ ]] || die "--seed must be a non-negative integer"
[ -z "$duration" ] || [[ "$duration" =~ ^[0-9]+([.][0-9]+)?$ ]] || die "--duration must be a number of seconds"
[ -z "$params" ] || [ -f "$params" ] || die "parameter file '$params' not found"
[ -n "$params" ] && params="$(cd "$(dirname "$params")" && pwd)/$(basename "$params")"
[ -z "$camera_config" ] || [ "$camera" = 1 ] || die "--camera-config needs --camera"
[ "$record_images" = 0 ] || [ "$camera" = 1 ] || die "--record-images needs --camera"
[ -z "$camera_config" ] || [ -f "$camera_config" ] || die "camera config '$camera_config' not found"
[ -n "$camera_config" ] && camera_config="$(cd "$(dirname "$camera_config")" && pwd)/$(basename "$camera_config")"

"$repo/scripts/setup.sh"
# shellcheck disable=SC1091
source "$repo/scripts/env.sh"            # loopback DDS, a ROS_DOMAIN_ID held for this run
# shellcheck disable=SC1091
source "$repo/scripts/lib/supervise.sh"
bp_script=sim.sh
bp_check_params "$params"

if [ -z "$duration" ]; then
  duration="$("$BALLPLATE_PYTHON" -c "from ballplate_common.scenarios import get_scenario; print(get_scenario('$scenario').duration_s)")"
fi
# ROS float parameters need a decimal point on the command line.
[[ "$duration" == *.* ]] || duration="$duration.0"
out="${out:-$repo/out/$scenario-$controller-$profile-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$out/logs"
out="$(cd "$out" && pwd)" bp_out="$out"
rm -f "$out/run.mcap" "$out/logs/pids"

if [ "$realtime" = 1 ]; then time_args=(-p time_mode:=realtime); sim_time=false; else time_args=(-p time_mode:=lockstep); sim_time=true; fi
common=(-p "use_sim_time:=$sim_time")
[ -n "$params" ] && common+=(--params-file "$params")

# The camera in the loop: the sim renders frames and publishes its truth as ground truth only, the
# vision node (sim time, the same camera config) publishes ball/state. Readers of joint_states:
# both controllers, the recorder (+ the vision node).
sim_camera="" vision_args="" readers=3 recorder_topics="" camera_meta=""
if [ "$camera" = 1 ]; then
  sim_camera="-p camera.enable:=true -p publish_ball_state:=false" camera_meta=",camera=virtual"
  readers=4
  if [ "$open_loop" = 1 ]; then
    # the simulator keeps publishing ball/state; in lockstep it waits for each period's estimate
    # (steering nothing) so that the vision node keeps up with the frames
    sim_camera="-p camera.enable:=true" camera_meta=",camera=virtual-open-loop"
    [ "$realtime" = 1 ] || sim_camera+=" -p camera.pace_with_vision:=true"
  fi
  # lockstep: no frame may be lost (the loop waits for its estimate); real time: newest frames win
  if [ "$realtime" = 1 ]; then vision_args="-p image_qos:=sensor_data"; else vision_args="-p image_qos:=reliable"; fi
  [ "$open_loop" = 1 ] && vision_args+=" -r ball/state:=vision/ball/state"
  if [ -n "$camera_config" ]; then
    sim_camera+=" -p camera.config:=$camera_config"; vision_args+=" -p camera_config:=$camera_config"
  fi
  # by default every topic of the graph but camera/image_raw (camera_info, truth, estimates stay)
  [ "$record_images" = 1 ] || recorder_topics=" -p topics:=[/clock,/plate/joint_states,/plate/effort_command,/ball/state,/ground_truth/ball/state,/vision/ball/state,/reference/x,/reference/y,/controller/x/internals,/controller/y/internals,/camera/camera_info,/diagnostics]"
fi

# The recorder reads plate/joint_states (the simulator counts it among the readers it waits for)
# only once it hears every writer of these: discovery is pairwise, the simulator seeing a node
# does not mean the recorder does. /clock has a writer only in lockstep (in real time the gate
# would wait for it until its timeout).
gate_topics="/plate/effort_command,/controller/x/internals,/controller/y/internals,/reference/x,/reference/y,/ball/state"
[ "$realtime" = 1 ] || gate_topics+=",/clock"
[ "$open_loop" = 1 ] && gate_topics+=",/vision/ball/state"     # the vision node's estimates, recorded
recorder_gate=" -p start_gate.topic:=/plate/joint_states -p start_gate.after:=[$gate_topics]"

# name  package  executable  arguments...
graph=(
  "recorder|ballplate_record|recorder|-p output:=$out/run.mcap -p run_metadata:=[scenario=$scenario,controller=$controller,profile=$profile,seed=$seed$camera_meta]$recorder_topics$recorder_gate"
  "reference|ballplate_control|reference|-p scenario:=$scenario"
  "controller_x|ballplate_control|controller|-r __node:=controller_x -p axis:='x' -p mode:=$controller -p seed:=$seed"
  "controller_y|ballplate_control|controller|-r __node:=controller_y -p axis:='y' -p mode:=$controller -p seed:=$seed"
)
[ "$camera" = 1 ] && graph+=("vision|ballplate_vision|vision|$vision_args")
# the simulator last: its end is the run's end
graph+=("sim|ballplate_sim|sim|-p use_sim_time:=false -p profile:=$plant_set -p duration:=$duration -p seed:=$seed -p wait_for_subscribers:=$readers $sim_camera ${time_args[*]}")
names=(); for entry in "${graph[@]}"; do names+=("${entry%%|*}"); done
graph[0]+="$(bp_expected_nodes "${names[@]}")"

if [ "$dry_run" = 1 ]; then
  for entry in "${graph[@]}"; do
    IFS='|' read -r name pkg exe args <<<"$entry"
    # shellcheck disable=SC2206,SC2207
    cmd=($(bp_exe "$pkg" "$exe") --ros-args "${common[@]}" ${args}); echo "${cmd[*]}"
  done
  exit 0
fi
bp_check_domain
echo "ballplate: $scenario / $controller / $profile, $duration s $([ "$realtime" = 1 ] && echo real-time || echo lockstep)$([ "$camera" = 1 ] && { [ "$open_loop" = 1 ] && echo ", camera open loop" || echo ", camera in the loop"; })," \
     "ROS_DOMAIN_ID=$ROS_DOMAIN_ID ($BALLPLATE_ROS ROS), output in $out"

bp_traps
trap 'bp_stop' EXIT                 # whatever ends the script, no node outlives it
for entry in "${graph[@]}"; do
  IFS='|' read -r name pkg exe args <<<"$entry"
  # shellcheck disable=SC2046,SC2086
  bp_start "$name" $(bp_exe "$pkg" "$exe") --ros-args "${common[@]}" ${args}
done

# The simulator paces the run; any other node ending first stops it (bp_watch names it).
bp_watch sim ""
if [ "$bp_end" = lead ] && [ "${bp_rc[sim]}" != 0 ]; then
  bp_died sim "stopped with $(bp_status_text "${bp_rc[sim]}")"
  grep -E 'ERROR|error|fatal' "$out/logs/sim.log" | tail -n 5 >&2 || true
fi
# A moment for the recorder to write what it has received (the final samples), then the rest
# stop (the recorder finishes run.mcap on SIGTERM) before the bag is analysed.
[ "$bp_end" != lead ] || sleep "${BALLPLATE_RECORDER_DRAIN_S:-0.5}"
# shellcheck disable=SC2119
bp_stop
bp_check_exits
bp_conclude "$scenario" 1
