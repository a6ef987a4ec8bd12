# shellcheck shell=bash
# The run supervisor shared by sim.sh and hw.sh (sourced after env.sh; set bp_script, then bp_graph).
# Every node runs in its own session (setsid: a Ctrl-C to the script's group does not reach it)
# with its own log. The run is one unit: the first node to end before the run does stops all of
# them (named, with its exit code and the tail of its log), the stop is ordered (hw.sh stops the
# driver first), a node still there 5 s after SIGTERM is named and killed, and the run ends with
# one summary line and a non-zero exit whenever anything failed (docs/graph.md, "Supervision").

bp_script="${bp_script:-ballplate}" bp_out="${bp_out:-}"   # the caller's name; bp_graph sets bp_out
bp_pids=() bp_names=()          # nodes still to be reaped, in start order
declare -A bp_rc=()             # exit status of each node that has ended
declare -A bp_named=()          # nodes whose end is already among the causes
bp_causes=()                    # why the run failed, for the summary line
bp_interrupted=""               # INT or TERM once a signal arrived
bp_end=""                       # how bp_watch returned: lead | time | died | signal

# The script's messages go to a copy of its stderr: the waits run with stderr to /dev/null, to
# hide bash's own job notices ("Killed ..."), since the node is named by bp_died instead.
exec {bp_stderr}>&2
bp_say() { echo "$bp_script: $*" >&"$bp_stderr"; }
bp_runcheck() { "$BALLPLATE_PYTHON" "$BALLPLATE_REPO/scripts/lib/runcheck.py" "$@"; }
# INT/TERM only set a flag: bp_watch (or a start-up wait) sees it and the run ends through the
# same ordered stop, register check and analysis as any other end
bp_traps() { trap 'bp_interrupted="${bp_interrupted:-INT}"' INT; trap 'bp_interrupted="${bp_interrupted:-TERM}"' TERM; }

bp_status_text() {   # 137 -> "code 137, killed by SIGKILL"
  if [ "$1" -gt 128 ] && [ "$1" -lt 160 ]; then echo "code $1, killed by SIG$(kill -l $(( $1 - 128 )))"; else echo "code $1"; fi
}
bp_pid_of() { local i; for i in "${!bp_names[@]}"; do [ "${bp_names[$i]}" = "$1" ] && { echo "${bp_pids[$i]}"; return 0; }; done; return 1; }
bp_name_of() { local i; for i in "${!bp_pids[@]}"; do [ "${bp_pids[$i]}" = "$1" ] && { echo "${bp_names[$i]}"; return 0; }; done; return 1; }
bp_alive() { local p; p="$(bp_pid_of "$1")" && kill -0 "$p" 2>/dev/null; }
_bp_reaped() {       # _bp_reaped PID STATUS: record and forget a node that has ended
  local i
  for i in "${!bp_pids[@]}"; do
    if [ "${bp_pids[$i]}" = "$1" ]; then
      bp_rc[${bp_names[$i]}]="$2"; unset 'bp_pids[i]' 'bp_names[i]'
      bp_pids=("${bp_pids[@]}") bp_names=("${bp_names[@]}"); return 0
    fi
  done
}

# bp_graph sim|hw OPTION...: the script's options, checked, and the graph they choose, from its one
# description (python -m ballplate_bringup.graph_cli; bad options, names, files or devices: its
# one-line error, exit 2, nothing started). Sets the nodes in start order (bp_nodes), the run's
# facts as arrays run_KEY (run_out, run_scenario, run_duration, run_dry_run, run_title, run_lead;
# hw.sh also run_emulated, run_port, run_registers, run_driver_files) and bp_out.
bp_nodes=()
declare -A bp_node_exe=() bp_node_args=() bp_node_dds=()
# shellcheck disable=SC2034  # the facts bp_graph sets, read by the scripts that source this file
run_out="" run_scenario="" run_duration="" run_dry_run="" run_title="" run_lead="" run_emulated="" \
  run_port="" run_registers="" run_driver_files=()
bp_graph() {
  local table key rest pkg exe dds
  table="$("$BALLPLATE_PYTHON" -m ballplate_bringup.graph_cli "$@")" || exit $?
  while IFS='|' read -r key rest; do
    if [[ "$key" == @* ]]; then
      eval "run_${key#@}=($rest)"     # words quoted by shlex.quote: eval only rebuilds them
    else
      IFS='|' read -r pkg exe dds rest <<<"$rest"
      bp_nodes+=("$key") bp_node_exe[$key]="$pkg $exe" bp_node_dds[$key]="$dds" bp_node_args[$key]="$rest"
    fi
  done <<<"$table"
  bp_out="${run_out[0]}"
}
# bp_command NAME: bp_argv = the node's command line, its executable (bp_exe) and ROS arguments;
# a real-time loop's node (the table's DDS profile column) gets its profile, unless the user opened
# DDS (BALLPLATE_DDS_OPEN=1: their settings for every node)
bp_command() {
  bp_argv=()
  if [ -n "${bp_node_dds[$1]}" ] && [ "${BALLPLATE_DDS_OPEN:-}" != 1 ]; then
    bp_argv=(env "FASTRTPS_DEFAULT_PROFILES_FILE=$(dirname "$BALLPLATE_DDS_PROFILE")/${bp_node_dds[$1]}")
  fi
  # shellcheck disable=SC2086,SC2207
  bp_argv+=($(bp_exe ${bp_node_exe[$1]}))
  eval "bp_argv+=(${bp_node_args[$1]})"
}
# bp_dry_run: the command lines, one per node, in start order
bp_dry_run() { local name; for name in "${bp_nodes[@]}"; do bp_command "$name"; echo "${bp_argv[*]}"; done; }
# bp_start_node NAME [PREFIX...]: start a node of the graph (PREFIX: e.g. nice -n -10)
bp_start_node() { local name="$1"; shift; bp_command "$name"; bp_start "$name" "$@" "${bp_argv[@]}"; }

# bp_start NAME CMD...: start a node (its pid also goes to OUT/logs/pids)
bp_start() {
  local name="$1"; shift
  setsid "$@" >"$bp_out/logs/$name.log" 2>&1 {bp_stderr}>&- &
  bp_pids+=($!) bp_names+=("$name")
  echo "$name $!" >> "$bp_out/logs/pids"
}

# bp_viewer_url LEAD: with --view (run_view), print the viewer's URL once it listens (its log says
# it; at most 15 s); its process or LEAD ending first stops the wait (bp_watch then names it).
# The viewer runs in the recorder's process (ballplate_bringup.observers), so in its log.
bp_viewer_url() {
  [ -n "${run_view[0]:-}" ] || return 0
  local url _
  for _ in $(seq 150); do
    url="$(grep -o -m1 'viewer: serving ws://[^ ]*' "$bp_out/logs/recorder.log" 2>/dev/null || true)"
    if [ -n "$url" ]; then
      echo "viewer:  ${url#viewer: serving }  (Foxglove: Open connection, Foxglove WebSocket, this URL; docs/viewer.md)"
      return 0
    fi
    { bp_alive recorder && { [ -z "$1" ] || bp_alive "$1"; }; } || return 0
    sleep 0.1
  done
}

# bp_died NAME TEXT: a cause, with the tail of the node's log
bp_died() {
  bp_say "error: $1 $2; the end of $bp_out/logs/$1.log:"
  tail -n 5 "$bp_out/logs/$1.log" 2>/dev/null | sed 's/^/  | /' >&"$bp_stderr" || true
  bp_causes+=("$1 $2") bp_named[$1]=1
}

# bp_watch LEAD SECONDS: wait for the first of: LEAD ending (the run's natural end; "" = none),
# SECONDS passing ("" = no limit), any other node ending (a failure, named), INT/TERM.
bp_watch() { _bp_watch "$@" 2>/dev/null; }
_bp_watch() {
  local lead="$1" timer="" who status name
  [ -z "$2" ] || { sleep "$2" & timer=$!; }
  bp_end=""
  while [ -z "$bp_end" ]; do
    if [ -n "$bp_interrupted" ]; then bp_end=signal; break; fi
    if [ "${#bp_pids[@]}" = 0 ] && [ -z "$timer" ]; then bp_end=lead; break; fi
    who=""
    wait -n -p who "${bp_pids[@]}" $timer && status=0 || status=$?
    [ -n "${who:-}" ] || continue                     # a signal interrupted the wait
    if [ "$who" = "$timer" ]; then bp_end=time timer=""; break; fi
    name="$(bp_name_of "$who")"
    _bp_reaped "$who" "$status"
    if [ "$name" = "$lead" ]; then bp_end=lead; else bp_died "$name" "exited during the run ($(bp_status_text "$status"))"; bp_end=died; fi
  done
  [ -z "$timer" ] || { kill "$timer" 2>/dev/null; wait "$timer" 2>/dev/null || true; }
}

# bp_wait_until SECONDS CMD...: 0 once CMD succeeds (a start-up wait); 1 when SECONDS passed, a
# signal arrived or a node ended first (then named, bp_end=died)
bp_wait_until() { _bp_wait_until "$@" 2>/dev/null; }
_bp_wait_until() {
  local tenths=$(( $1 * 10 )) i status; shift
  for (( ; tenths > 0; tenths-- )); do
    "$@" && return 0
    [ -z "$bp_interrupted" ] || return 1
    for i in "${!bp_pids[@]}"; do
      if ! kill -0 "${bp_pids[$i]}" 2>/dev/null; then
        local name="${bp_names[$i]}" pid="${bp_pids[$i]}"
        if wait "$pid" 2>/dev/null; then status=0; else status=$?; fi
        _bp_reaped "$pid" "$status"
        bp_died "$name" "exited during start-up ($(bp_status_text "$status"))"; bp_end=died
        return 1
      fi
    done
    sleep 0.1
  done
  "$@"
}

# bp_stop [NAME...]: stop the named nodes (every node left when none is named, newest first), one
# at a time: SIGTERM, then the next once it has exited. Stopped together, a node destroying its
# DDS participant while a peer's leaving reached it hung for good (Fast DDS 2.14: set_listener
# waits for a discovery callback that waits for it; docs/graph.md, "Teardown"). A node still
# there 5 s after SIGTERM is named, its Python stacks go to its log (SIGUSR1, faulthandler) and
# the script's output, and it is killed. Exit statuses go to bp_rc.
bp_stop() { _bp_stop "$@" 2>/dev/null; }
_bp_stop() {
  local -; set +e                 # the end of a run must not stop half-way
  local targets=() name i
  if [ $# = 0 ]; then
    for (( i = ${#bp_names[@]} - 1; i >= 0; i-- )); do targets+=("${bp_names[$i]}"); done
  else
    for name; do bp_pid_of "$name" >/dev/null && targets+=("$name"); done
  fi
  for name in "${targets[@]}"; do _bp_stop_one "$name"; done
}
_bp_stop_one() {
  local name="$1" pid _
  pid="$(bp_pid_of "$name")" || return 0
  kill -TERM -- "-$pid" 2>/dev/null || true
  for _ in $(seq 250); do kill -0 "$pid" 2>/dev/null || break; sleep 0.02; done
  if kill -0 "$pid" 2>/dev/null; then
    bp_say "error: $name did not exit 5 s after SIGTERM; its stacks go to logs/$name.log (SIGUSR1), then it is killed"
    kill -USR1 -- "-$pid" 2>/dev/null || true
    sleep 1                       # faulthandler writes from the signal handler itself
    kill -KILL -- "-$pid" 2>/dev/null || true
    # the stacks, in the script's output too (a CI log is often all there is)
    sed -n '/^\(Current thread\|Thread\) 0x/,$p' "$bp_out/logs/$name.log" 2>/dev/null | head -n 80 | sed "s/^/  $name | /" >&"$bp_stderr" || true
  fi
  if wait "$pid" 2>/dev/null; then _bp_reaped "$pid" 0; else _bp_reaped "$pid" "$?"; fi
}

# bp_check_exits [NAME...]: every node that ended non-zero and is not yet a cause becomes one
# (the named ones are judged by the caller, e.g. the driver by its torque-off line)
bp_check_exits() {
  local -; set +e                 # the end of a run must not stop half-way
  local name
  for name in "${!bp_rc[@]}"; do
    [[ " $* " == *" $name "* ]] && continue
    [ "${bp_rc[$name]}" = 0 ] || [ -n "${bp_named[$name]:-}" ] || \
      bp_died "$name" "exited with $(bp_status_text "${bp_rc[$name]}") when stopped"
  done
}

# bp_check_domain: a domain set by hand (not claimed for this run by a caller) must be empty: no
# process on this host holds its DDS ports (another graph's nodes would mix into this run's bag)
bp_check_domain() {
  [ "${BALLPLATE_DOMAIN_BY_HAND:-0}" = 1 ] || return 0
  local others
  others="$(bp_runcheck domain-empty "$ROS_DOMAIN_ID")" || {
    bp_say "error: ROS_DOMAIN_ID=$ROS_DOMAIN_ID (set by hand) is in use on this host: ${others:-?}." \
           "Stop that graph, or unset ROS_DOMAIN_ID to get a free domain"
    exit 2
  }
}

# bp_conclude SCENARIO ANALYSE: analyse the bag (ANALYSE=1), print the headline metrics and one
# summary line with every cause, and exit 0 (clean), 1 (a failure) or 130 (interrupted).
bp_conclude() {
  local -; set +e                 # the end of a run must not stop half-way
  local scenario="$1" analyse="$2" out="$bp_out" args=() cause figures status
  rm -f "$out/metrics.json"
  if [ "$analyse" = 1 ]; then
    if [ ! -s "$out/run.mcap" ]; then
      bp_causes+=("no bag was recorded (see $out/logs/recorder.log)")
    elif "$BALLPLATE_PYTHON" -m ballplate_record.analyze "$out/run.mcap" --scenario "$scenario" --out "$out" --json \
           >"$out/logs/analyze.log" 2>&1; then
      tail -n 1 "$out/logs/analyze.log" > "$out/metrics.json"
    else
      tail -n 5 "$out/logs/analyze.log" >&2
      bp_causes+=("the analysis of the bag failed (see $out/logs/analyze.log)")
    fi
  fi
  for cause in "${bp_causes[@]}"; do args+=(--cause "$cause"); done
  bp_runcheck conclude "$bp_script" "$out/metrics.json" --bag "$out/run.mcap" --logs "$out/logs" --interrupted "$bp_interrupted" "${args[@]}" && status=0 || status=$?
  figures="$(find "$out" -maxdepth 1 -name '*.png' | sort | paste -sd ',' | sed 's/,/, /g')"
  [ ! -s "$out/run.mcap" ] || echo "bag:     $out/run.mcap"
  [ ! -f "$out/metrics.json" ] || echo "metrics: $out/metrics.json"
  [ -z "$figures" ] || echo "figures: $figures"
  echo "logs:    $out/logs"
  exit "$status"
}
