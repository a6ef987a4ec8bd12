"""Replay a recorded run: re-publish its topics with their recorded timing or in lockstep.

    python -m ballplate_record.replay BAG [--rate R | --lockstep] [--topics T ...]
                                          [--exclude T ...] [--remap FROM:=TO ...]
                                          [--answers N] [--wait-subscribers N] [--list]

*Timed* (default): every selected message is published at its recorded receive time
(``log_time``) scaled by ``1/--rate``, in recorded order. A recorded ``/clock`` is replayed like
any topic, so ``use_sim_time`` nodes follow it.

*Lockstep* (``--lockstep``): messages go out in the order of their sample times -- the header
stamp where the type starts with a ``std_msgs/Header``, the clock value for ``/clock``, else the
receive time -- with ``/clock`` first and the step topic (``plate/joint_states``) last at equal
times; that is the order the lockstep simulator publishes a step in. ``/clock`` comes from the bag
(synthesised at each step's stamp if the bag has none, e.g. a hardware run). After each step
message the replay waits until the answers to that step have arrived on ``--wait-for``
(``plate/effort_command``: as many distinct joint names stamped with the step's stamp as the
recorded run had, or ``--answers N``), re-sending the step message every ``--resend-period`` s,
so a controller under test sees exactly the recorded inputs (open-loop replay) as fast as it
answers. With ``--answers 0`` it paces only by the reliable subscribers' acknowledgements.

Open-loop replay of a controller against the recorded sensor stream::

    python -m ballplate_record.replay run.mcap --lockstep \
        --topics /clock ball/state plate/joint_states reference/x reference/y
    # plus controller_x/_y (use_sim_time:=true) and a recorder of plate/effort_command

Each topic is published with the QoS recorded in its channel's ``offered_qos_profiles`` (the
strongest reliability/durability offered, since a reliable transient-local writer serves every
reader; recorded depth, or ``--qos-depth`` where the recording says 0 = unknown).

The rooms: ``replay_source`` reads the bag (topics, QoS, messages; read-only), ``replay_plan``
decides what goes out when (timed order, lockstep batches and /clock, the start gate), both pure;
``replay_node`` is the ROS glue; this module is the command line, which imports rclpy only once
the bag and the options have been checked (``--list`` needs no ROS graph).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .bag import BagError
from .replay_plan import published_topics
from .replay_source import DEFAULT_ANSWER_TOPIC, DEFAULT_STEP_TOPIC, absolute, describe, load_source, parse_remaps


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='python -m ballplate_record.replay',
        description='Re-publish a recorded ballplate run (MCAP) with its recorded timing, or in '
        'lockstep with /clock for open-loop controller replay.',
        epilog='ROS arguments go after --ros-args (e.g. --ros-args -r __ns:=/replayed).',
    )
    ap.add_argument('bag', type=Path)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument('--rate', type=float, default=1.0, help='timed replay speed factor (default 1)')
    mode.add_argument(
        '--lockstep',
        action='store_true',
        help='publish /clock and the messages in sample order, each step once answered',
    )
    ap.add_argument(
        '--topics', nargs='+', metavar='TOPIC', help='replay only these (default: all but /rosout, /parameter_events)'
    )
    ap.add_argument('--exclude', nargs='+', default=[], metavar='TOPIC', help='do not replay these')
    ap.add_argument(
        '--remap', nargs='+', default=[], metavar='FROM:=TO', help='publish a recorded topic under another name'
    )
    ap.add_argument(
        '--step-topic',
        default=DEFAULT_STEP_TOPIC,
        help=f'lockstep: the topic whose messages are steps (default {DEFAULT_STEP_TOPIC})',
    )
    ap.add_argument(
        '--wait-for',
        default=DEFAULT_ANSWER_TOPIC,
        metavar='TOPIC',
        help=f'lockstep: JointState answers to a step (default {DEFAULT_ANSWER_TOPIC})',
    )
    ap.add_argument(
        '--answers',
        type=int,
        default=None,
        metavar='N',
        help='lockstep: distinct joint names to await per step (default: as recorded; '
        '0: pace by acknowledgements only)',
    )
    ap.add_argument(
        '--wait-subscribers',
        type=int,
        default=None,
        metavar='N',
        help='start once the step topic has N readers (default: 1 lockstep, 0 timed)',
    )
    ap.add_argument(
        '--wait-publishers',
        type=int,
        default=None,
        metavar='N',
        help='lockstep: start once the answer topic has N writers (default: --answers)',
    )
    ap.add_argument(
        '--answer-timeout',
        type=float,
        default=10.0,
        metavar='S',
        help='lockstep: give up (exit 2) when a step is unanswered this long (wall s)',
    )
    ap.add_argument(
        '--resend-period',
        type=float,
        default=0.2,
        metavar='S',
        help='lockstep: re-send an unanswered step message this often (wall s)',
    )
    ap.add_argument('--startup-timeout', type=float, default=60.0, metavar='S')
    ap.add_argument(
        '--settle',
        type=float,
        default=0.2,
        metavar='S',
        help='wall seconds every reader must stay matched before the first message',
    )
    ap.add_argument(
        '--qos-depth', type=int, default=100, help='history depth where the recording has none (rmw reports 0)'
    )
    ap.add_argument('--include-hidden', action='store_true', help='also /rosout, /parameter_events')
    ap.add_argument('--list', action='store_true', help='print the topics and the QoS, then exit')
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in argv:  # everything after it is rcl's (see --help)
        at = argv.index('--ros-args')
        argv, ros_args = argv[:at], argv[at:]
    opts = build_parser().parse_args(argv)
    if not opts.rate > 0.0:
        print('error: --rate must be > 0', file=sys.stderr)
        return 1
    try:
        source = load_source(
            opts.bag,
            opts.topics,
            opts.exclude,
            parse_remaps(opts.remap),
            opts.step_topic,
            opts.qos_depth,
            opts.include_hidden,
        )
        if opts.answers is None:
            opts.answers = source.answers_per_stamp.get(absolute(opts.wait_for), 0) if opts.lockstep else 0
        if opts.answers < 0:
            raise ValueError('--answers must be >= 0')
        if opts.wait_subscribers is None:
            opts.wait_subscribers = 1 if opts.lockstep else 0
        if opts.wait_publishers is None:
            opts.wait_publishers = opts.answers
        if opts.lockstep and source.published_name(opts.step_topic) is None:
            raise ValueError(f'--lockstep needs the step topic {absolute(opts.step_topic)} among the replayed topics')
    except (BagError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if source.truncated:
        print(f'note: {source.path} is truncated (no footer): replaying its complete records', file=sys.stderr)
    for text in source.lost:
        print(f'note: {source.path}: {text}; replaying the other chunks', file=sys.stderr)
    if opts.list:
        print(describe(source))
        return 0
    answer_topic = absolute(opts.wait_for)
    if opts.lockstep and opts.answers and answer_topic in published_topics(source, True):
        print(
            f'error: {answer_topic} is both replayed and awaited as the answer topic: drop it '
            f'(--exclude {answer_topic}) or remap it (--remap {answer_topic}:=/recorded{answer_topic})',
            file=sys.stderr,
        )
        return 1

    from ballplate_common.rosutil import run_node

    from .replay_node import ReplayNode

    def factory():
        try:
            return ReplayNode(source, opts)
        except BagError as exc:
            print(f'error: {exc}', file=sys.stderr)
            raise SystemExit(1) from None

    return run_node(factory, ['replay'] + ros_args, executor_kind='single')


if __name__ == '__main__':
    sys.exit(main())
