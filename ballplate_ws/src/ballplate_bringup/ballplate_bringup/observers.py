"""The recorder and the viewer in one process: what ``sim.sh --view`` and ``hw.sh --view`` start
(docs/viewer.md, "In the recorder's process").

    observers --ros-args RECORDER_ARGS... --viewer --ros-args VIEWER_ARGS...

Why one process: a DDS writer sends each sample once to each participant (process) that reads
it. A viewer of its own was one more participant reading the simulator's ``ball/state`` and
``plate/joint_states``, so each of those writes, before the controllers' trigger, sent one more
datagram and woke one more process: that alone cost the real-time loop's sample -> command p50
x1.43 (bench/bench_viewer.py, ``bare-reader``, a reader that drops what it takes), and a second
such reader in the same process cost nothing more (``bare-reader-2nodes``, x1.45). The recorder
reads every topic already, so the viewer beside it adds no datagram: its readers share the
recorder's participant. The viewer runs as run_node's companion, on a thread and an executor of
its own, idle-scheduled; the recorder's threads keep their priority.

The recorder is the process's main node (its exit code, its file finished at exit); a viewer that
cannot start (a port in use: 2) ends the process, as its own process did.
"""

from __future__ import annotations

import sys

VIEWER_ARGS = '--viewer'  #: what starts the viewer's own arguments (rclpy's cli_args)


def split_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the recorder's argv, the viewer's ROS arguments); ValueError without VIEWER_ARGS."""
    if VIEWER_ARGS not in argv:
        raise ValueError(f'observers: error: no {VIEWER_ARGS} ARGS... on the command line')
    at = argv.index(VIEWER_ARGS)
    return argv[:at], argv[at + 1 :]


def main(argv: list[str] | None = None) -> int:
    try:
        own, viewer_args = split_args(list(sys.argv if argv is None else argv))
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    from ballplate_bringup.viewer_node import ViewerNode
    from ballplate_record import recorder_node

    def make_viewer() -> ViewerNode:
        # its arguments only (the recorder's output:=... is no parameter of the viewer's); the
        # graph gives it the common ones (use_sim_time, the user's --params file) among them
        return ViewerNode(own_process=False, cli_args=viewer_args, use_global_arguments=False)

    return recorder_node.run(own, companions=[make_viewer])


if __name__ == '__main__':
    raise SystemExit(main())
