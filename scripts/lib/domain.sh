# shellcheck shell=bash
# Sourced by scripts/env.sh and .ci/run: a ROS_DOMAIN_ID that no other ballplate run on this
# machine uses while this one lives. A domain is claimed by an flock(2) on a file per id in
# $BALLPLATE_DOMAIN_LOCK_DIR (default ${XDG_RUNTIME_DIR:-/tmp}/ballplate-domains); the lock is held
# by an open descriptor that every child inherits, so it lasts as long as the run's last process
# (ballplate_common.testing.claim_domain takes the same locks from Python). Pure bash + flock.
#
# bp_claim_domain WHO: leaves ROS_DOMAIN_ID and BALLPLATE_DOMAIN_CLAIMED (= the id) exported.
#  - BALLPLATE_DOMAIN_CLAIMED equal to ROS_DOMAIN_ID: the caller holds it for this run (the lock
#    is taken here too when the caller no longer holds it); no check.
#  - ROS_DOMAIN_ID set by hand: claim exactly that id; held by another run -> error naming it
#    (return 2). Sets BALLPLATE_DOMAIN_BY_HAND=1 (the scripts then check that it is empty).
#  - unset: the first free id of BALLPLATE_DOMAIN_IDS (default 10-99), starting at one derived
#    from the PID so that runs started together rarely contend for the same file; an id whose
#    DDS ports are in use on this host (a graph that takes no lock) is skipped.
bp_claim_domain() {
  local who="$1" dir="${BALLPLATE_DOMAIN_LOCK_DIR:-${XDG_RUNTIME_DIR:-/tmp}/ballplate-domains}"
  local range="${BALLPLATE_DOMAIN_IDS:-10-99}" lo hi n k id
  BALLPLATE_DOMAIN_BY_HAND=0
  mkdir -p "$dir" 2>/dev/null && [ -w "$dir" ] || { echo "error: cannot create the domain lock directory $dir" >&2; return 2; }
  if [ -n "${ROS_DOMAIN_ID:-}" ] && [ "${BALLPLATE_DOMAIN_CLAIMED:-}" = "$ROS_DOMAIN_ID" ]; then
    # the caller's claim; taken over here if the caller has let go of it already (a test's
    # environment dropped while the run goes on), else the caller's lock is the one that counts
    _bp_lock_domain "$dir" "$ROS_DOMAIN_ID" "$who" || true
    return 0
  fi
  if [ -n "${ROS_DOMAIN_ID:-}" ]; then
    [[ "$ROS_DOMAIN_ID" =~ ^[0-9]+$ ]] || { echo "error: ROS_DOMAIN_ID='$ROS_DOMAIN_ID' is not a number" >&2; return 2; }
    if ! _bp_lock_domain "$dir" "$ROS_DOMAIN_ID" "$who"; then
      echo "error: ROS_DOMAIN_ID=$ROS_DOMAIN_ID is in use by another ballplate run ($(cat "$dir/$ROS_DOMAIN_ID.lock" 2>/dev/null || echo unknown));" \
           "unset ROS_DOMAIN_ID to get a free one" >&2
      return 2
    fi
    # shellcheck disable=SC2034  # read by supervise.sh
    BALLPLATE_DOMAIN_BY_HAND=1
  else
    [[ "$range" =~ ^([0-9]+)-([0-9]+)$ ]] || { echo "error: BALLPLATE_DOMAIN_IDS='$range' is not LO-HI" >&2; return 2; }
    lo="${BASH_REMATCH[1]}" hi="${BASH_REMATCH[2]}" n=$(( hi - lo + 1 )) id=""
    for (( k = 0; k < n; k++ )); do
      id=$(( lo + ($$ + k) % n ))
      if _bp_lock_domain "$dir" "$id" "$who"; then
        _bp_ports_busy "$id" || break
        _bp_unlock_domain                                # a graph that takes no lock is on it
      fi
      id=""
    done
    [ -n "$id" ] || { echo "error: every ROS_DOMAIN_ID in $range is held by another ballplate run (see $dir)" >&2; return 2; }
    ROS_DOMAIN_ID="$id"
  fi
  export ROS_DOMAIN_ID BALLPLATE_DOMAIN_CLAIMED="$ROS_DOMAIN_ID"
}

# _bp_ports_busy ID: 0 when a UDP socket on this host is bound in the domain's RTPS port range
# (7400 + 250 ID ... + 249, the default mapping): a DDS participant is on that domain
_bp_ports_busy() {
  local lo=$(( 7400 + 250 * $1 )) addr rest port
  while read -r _ addr rest; do
    [[ "$addr" == *:* ]] || continue                   # the header line
    port=$(( 16#${addr##*:} ))
    (( port >= lo && port < lo + 250 )) && return 0
  done < <(cat /proc/net/udp /proc/net/udp6 2>/dev/null)
  return 1
}
_bp_unlock_domain() { exec {BALLPLATE_DOMAIN_FD}>&-; unset BALLPLATE_DOMAIN_FD; }

# _bp_lock_domain DIR ID WHO: 0 once this shell holds DIR/ID.lock (its descriptor stays open).
_bp_lock_domain() {
  local file="$1/$2.lock" fd
  [ ! -e "$file" ] || [ -w "$file" ] || return 1      # another user's run
  { exec {fd}<>"$file"; } 2>/dev/null || return 1     # <> : opening must not truncate a holder's note
  if flock -n "$fd"; then
    echo "$3, pid $$, since $(date '+%F %T')" > "$file"
    # shellcheck disable=SC2034  # the descriptor that holds the lock (for a reader of the shell)
    BALLPLATE_DOMAIN_FD="$fd"
    return 0
  fi
  exec {fd}>&-
  return 1
}
