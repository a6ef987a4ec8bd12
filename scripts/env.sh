# shellcheck shell=bash disable=SC2317
# (SC2317: each `return N 2>/dev/null || exit N` below reaches its exit when this file is run
# instead of sourced; shellcheck takes the exit for unreachable)
# Sourced by every ballplate script (and by you, for a shell: `source scripts/env.sh`).
# Puts the workspace on the path and keeps DDS on this machine's loopback.
# Where ROS 2 Jazzy is installed system-wide and the workspace was built with its colcon
# (ballplate_ws/install/setup.bash exists and ros2 is on PATH), that install is used; otherwise
# the .venv/ made by scripts/setup.sh.
_bp_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export BALLPLATE_REPO="$_bp_repo"
export BALLPLATE_WS="$_bp_repo/ballplate_ws"

# DDS stays on this host: the project's Fast DDS profile (shared memory + UDP on 127.0.0.1, no
# multicast, 127.0.0.1 as the initial peer) with SYSTEM_DEFAULT, so that the rmw takes discovery
# from the profile (with LOCALHOST, rmw_fastrtps adds a transport of its own on every interface:
# docs/reliability.md, "Network"). A caller's LOCALHOST means the same and gets the profile too.
# Anything wider is the user's explicit choice: BALLPLATE_DDS_OPEN=1 keeps their own settings.
export BALLPLATE_DDS_PROFILE="$_bp_repo/ballplate_ws/src/ballplate_common/ballplate_common/config/fastdds_loopback.xml"
if [ "${BALLPLATE_DDS_OPEN:-}" = 1 ]; then
  # a shell that sourced env.sh before still exports the loopback profile: drop it
  [ "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" != "$BALLPLATE_DDS_PROFILE" ] || unset FASTRTPS_DEFAULT_PROFILES_FILE
  [ "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" != SYSTEM_DEFAULT ] || unset ROS_AUTOMATIC_DISCOVERY_RANGE
  echo "ballplate: note: BALLPLATE_DDS_OPEN=1: DDS as configured by ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-SUBNET (default)}${FASTRTPS_DEFAULT_PROFILES_FILE:+ and $FASTRTPS_DEFAULT_PROFILES_FILE}, reachable beyond this host" >&2
else
  case "${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}" in
    LOCALHOST|SYSTEM_DEFAULT) ;;
    *) echo "error: ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE would open the graph beyond this host; set BALLPLATE_DDS_OPEN=1 to do that on purpose (docs/reliability.md, \"Network\")" >&2
       return 1 2>/dev/null || exit 1;;
  esac
  if [ -n "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ] && [ "$FASTRTPS_DEFAULT_PROFILES_FILE" != "$BALLPLATE_DDS_PROFILE" ]; then
    echo "error: FASTRTPS_DEFAULT_PROFILES_FILE=$FASTRTPS_DEFAULT_PROFILES_FILE replaces ballplate's loopback profile; set BALLPLATE_DDS_OPEN=1 to use a profile of your own" >&2
    return 1 2>/dev/null || exit 1
  fi
  [ -r "$BALLPLATE_DDS_PROFILE" ] || { echo "error: the loopback DDS profile $BALLPLATE_DDS_PROFILE is missing" >&2; return 1 2>/dev/null || exit 1; }
  export FASTRTPS_DEFAULT_PROFILES_FILE="$BALLPLATE_DDS_PROFILE"
  export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
fi
# Each run holds a domain of its own (a lock per domain id, scripts/lib/domain.sh) so parallel
# runs and tests never hear each other; a ROS_DOMAIN_ID set by hand that another run holds is an
# error (status 2).
# shellcheck disable=SC1091  # the path is computed at run time: shellcheck cannot follow it
source "$_bp_repo/scripts/lib/domain.sh"
bp_claim_domain "$(basename "$0")" || return 2 2>/dev/null || exit 2

if [ -z "${BALLPLATE_USE_VENV:-}" ] && command -v ros2 >/dev/null 2>&1 && [ -f "$BALLPLATE_WS/install/setup.bash" ]; then
  BALLPLATE_ROS=system
  # shellcheck disable=SC1091  # colcon writes it at build time
  source "$BALLPLATE_WS/install/setup.bash"
  BALLPLATE_PYTHON="$(command -v python3)"
else
  BALLPLATE_ROS=venv
  if [ ! -x "$_bp_repo/.venv/bin/python" ] || [ ! -d "$BALLPLATE_WS/install" ]; then
    echo "error: ballplate is not set up: run scripts/setup.sh (or scripts/test.sh, which does it)" >&2
    return 1 2>/dev/null || exit 1
  fi
  export PATH="$_bp_repo/.venv/bin:$PATH"
  for _bp_pkg in "$BALLPLATE_WS"/install/*/; do
    case ":${AMENT_PREFIX_PATH:-}:" in *":${_bp_pkg%/}:"*) ;; *) export AMENT_PREFIX_PATH="${_bp_pkg%/}${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}";; esac
  done
  BALLPLATE_PYTHON="$_bp_repo/.venv/bin/python"
fi
export BALLPLATE_ROS BALLPLATE_PYTHON

# bp_exe PKG EXE: the command that starts an installed executable, `ros2 run` where the CLI
# exists, else the file ros2 run would resolve (install/PKG/lib/PKG/EXE).
bp_exe() {
  if [ "$BALLPLATE_ROS" = system ]; then
    echo "ros2 run $1 $2"
  else
    echo "$BALLPLATE_WS/install/$1/lib/$1/$2"
  fi
}

unset _bp_pkg
