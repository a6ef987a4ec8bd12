#!/usr/bin/env bash
# Run ballplate in its Docker image (docker/Dockerfile), built on first use.
#
#   docker/run.sh [--build] [--camera] [--serial] [--view] [--out DIR] [--dry-run] [-- COMMAND ...]
#
# Without COMMAND: the simulated AFLNN circle (scripts/sim.sh), its bag, metrics and figures in
# DIR (default ./out) under circle-aflnn/. --camera passes /dev/video0, --serial /dev/ttyUSB0
# (with the dialout group) through; --view publishes the viewer's port on the host's loopback
# only (127.0.0.1:8765) and, without COMMAND, runs the circle in real time with the viewer; see
# docker/README.md. --dry-run prints the docker commands.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { sed -n '2,11p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "run.sh: error: $*" >&2; exit 2; }

image="${BALLPLATE_IMAGE:-ballplate}" build=0 dry_run=0 view=0 out="$repo/out" devices=() ports=() cmd=()
while [ $# -gt 0 ]; do
  case "$1" in
    --build) build=1; shift;;
    --camera) devices+=(--device /dev/video0:/dev/video0 --group-add video); shift;;
    --serial) devices+=(--device /dev/ttyUSB0:/dev/ttyUSB0 --group-add dialout); shift;;
    # the host's loopback only: Foxglove on this machine, nobody else (docker/viewer.yaml)
    --view) view=1; ports=(-p 127.0.0.1:8765:8765); shift;;
    --out) out="${2:?--out needs a directory}"; shift 2;;
    --dry-run) dry_run=1; shift;;
    -h|--help) usage; exit 0;;
    --) shift; cmd=("$@"); break;;
    *) usage >&2; die "unknown option '$1'";;
  esac
done
if [ "${#cmd[@]}" -eq 0 ] && [ "$view" = 1 ]; then
  cmd=(scripts/sim.sh --scenario circle --controller aflnn --realtime --view --params docker/viewer.yaml
       --out /ballplate/out/circle-aflnn-view)
elif [ "${#cmd[@]}" -eq 0 ]; then
  cmd=(scripts/sim.sh --scenario circle --controller aflnn --out /ballplate/out/circle-aflnn)
fi
build_cmd=(docker build -f "$repo/docker/Dockerfile" -t "$image" "$repo")
# The container's own network namespace keeps DDS inside it; -it only with a terminal.
tty_args=(); [ -t 0 ] && tty_args=(-it)
run_cmd=(docker run --rm "${tty_args[@]}" -e ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
         -v "$out:/ballplate/out" "${devices[@]}" "${ports[@]}" "$image"
         bash -c '. /opt/ros/jazzy/setup.bash && . ballplate_ws/install/setup.bash && exec "$@"' bash "${cmd[@]}")
if [ "$dry_run" = 1 ]; then
  if [ "$build" = 1 ]; then printf '%q ' "${build_cmd[@]}"; echo; fi
  printf '%q ' "${run_cmd[@]}"; echo
  exit 0
fi
command -v docker >/dev/null 2>&1 || die "docker is not installed"
if [ "$build" = 1 ] || ! docker image inspect "$image" >/dev/null 2>&1; then "${build_cmd[@]}"; fi
mkdir -p "$out"
exec "${run_cmd[@]}"
