"""Small rclpy glue shared by every node: parameter declaration, stamps, and the spin pattern.

This is the only ballplate_common module that imports rclpy (lazily, inside functions that need
it), so the pure modules stay importable without ROS.
"""

from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any


def declare(
    node,
    name: str,
    default: Any,
    description: str,
    value_range: Sequence[float] | None = None,
    read_only: bool = False,
    choices: Sequence[str] | None = None,
):
    """Declare a parameter with a descriptor (description, range, read-only) and return its value.

    ``value_range`` is (lo, hi[, step]) for ints and floats (rclpy enforces it); ``choices`` is
    appended to the description (rcl has no enum constraint) and enforced here: a value outside
    them is a ValueError.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = description
    if choices:
        desc += ' One of: ' + ', '.join(choices) + '.'
    descriptor = ParameterDescriptor(description=desc, read_only=read_only)
    if value_range is not None:
        lo, hi = value_range[0], value_range[1]
        step = value_range[2] if len(value_range) > 2 else 0
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=int(step))]
        elif isinstance(default, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(lo), to_value=float(hi), step=float(step))
            ]
    value = node.declare_parameter(name, default, descriptor).value
    if choices and value not in choices:
        raise ValueError(f'parameter {name!r} = {value!r}: must be one of {", ".join(choices)}')
    return value


def declare_plant_params(node, prefix: str = 'plant'):
    """Declare every PlantParams field as ``<prefix>.<field>`` on top of the named ``profile``.

    The simulator reads its "true" plant this way and a controller its design model, from the
    same YAML files (``--params-file .../plant_hardware.yaml``).
    """
    from dataclasses import fields

    from ballplate_common.params import NAMED_SETS, PlantParams

    profile = declare(
        node,
        'profile',
        'paper',
        f'Named plant parameter set used as the base; individual {prefix}.* parameters override it.',
        choices=NAMED_SETS,
        read_only=True,
    )
    base = PlantParams.named(profile)
    values = {}
    for f in fields(PlantParams):
        default = getattr(base, f.name)
        if isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        values[f.name] = declare(
            node, f'{prefix}.{f.name}', default, f'Plant parameter {f.name} (SI units; docs/plant.md).', read_only=True
        )
    return PlantParams.from_mapping(values)


def stream_qos(transient: bool = False):
    """The QoS of the graph's own streams (samples, /clock, references, commands, internals).

    Reliable, KEEP_LAST ``interfaces.QUEUE_DEPTH``: a reliable writer drops a sample once depth
    newer ones are queued, so a stalled reader (the recorder on a loaded machine) loses nothing
    within that depth. ``transient`` (references only) adds transient-local durability, so a
    controller that starts late still gets the t = 0 reference; the sensor-like streams stay
    volatile, as the drivers and cameras they stand in for are, and every reader stays compatible.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ballplate_common.interfaces import QUEUE_DEPTH

    return QoSProfile(
        depth=QUEUE_DEPTH,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


def steady_clock():
    """A steady clock for timers that must run while simulated time stands still (lockstep)."""
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


class RefusedToStart(Exception):
    """A node that must not run as configured (run_node exits 2 with the text, without spinning)."""


class UnknownParameters(RefusedToStart):
    """Parameter overrides no ballplate node declares (run_node exits 2 naming each)."""


def check_network(node) -> None:
    """Refuse to run a node whose sockets reach beyond loopback while the project's loopback
    profile is meant to hold (ballplate_common.netguard: a profile that did not load); without the
    profile (a node started by hand, not through scripts/env.sh) say so once and run."""
    import os

    from ballplate_common import netguard

    problem = netguard.loopback_problem()
    if problem is None:
        return
    if os.environ.get(netguard.PROFILE_ENV):
        raise RefusedToStart(f'{node.get_name()}: error: {problem}')
    print(f'{node.get_name()}: warning: {problem}', file=sys.stderr, flush=True)


def undeclared_overrides(node) -> list[str]:
    """One message per parameter override (``--params-file``, ``-p``) the node did not declare and no
    other ballplate node declares either (ballplate_common.param_check): a misspelt key is named
    with the node's nearest valid name. rclpy keeps a node's overrides, the ones its name matched,
    wildcard sections included, in ``Node._parameter_overrides``."""
    from ballplate_common.param_check import load_registry, undeclared, unknown_message

    declared = set(node._parameters)
    try:
        registry = load_registry()
    except ValueError as exc:
        return [f'cannot check the parameter overrides: {exc}']
    return [
        unknown_message(key, node.get_name(), declared)
        for key in undeclared(node._parameter_overrides, declared, registry)
    ]


def _make_executor(kind: str):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def _check_started(node) -> None:
    """RefusedToStart when a parameter override is unknown or the node reaches beyond loopback."""
    unknown = undeclared_overrides(node)
    if unknown:
        raise UnknownParameters('\n'.join(f'{node.get_name()}: error: {text}' for text in unknown))
    check_network(node)


class _Companion(threading.Thread):
    """A node sharing the process (and so its DDS participant) with run_node's, made and spun on
    a thread and an executor of its own; ``code`` is its exit code once it ended."""

    def __init__(self, make_node: Callable[[], Any], executor_kind: str, stop: threading.Event):
        super().__init__(name='companion', daemon=True)
        self.make_node, self.executor_kind, self.stop = make_node, executor_kind, stop
        self.code: int | None = None

    def run(self) -> None:
        import rclpy

        node = None
        code = 0
        try:
            node = self.make_node()
            _check_started(node)
            executor = _make_executor(self.executor_kind)
            executor.add_node(node)
            try:
                while rclpy.ok() and not self.stop.is_set():
                    executor.spin_once(timeout_sec=0.1)
            finally:
                executor.remove_node(node)
                executor.shutdown(timeout_sec=1.0)  # as run_node's: let go of the node first
        except RefusedToStart as exc:
            print(exc, file=sys.stderr, flush=True)
            code = 2
        except Exception as exc:  # noqa: BLE001 - the process ends, visibly, with the companion
            import traceback

            traceback.print_exc()
            print(f'fatal: {type(exc).__name__}: {exc}', flush=True)
            code = 1
        finally:
            if node is not None:
                node.destroy_node()
            self.code = code


#: s run_node waits for its companions to end once it stops (the supervisor kills after 5 s)
COMPANION_STOP_S = 3.0


def run_node(
    make_node: Callable[[], Any],
    args=None,
    executor_kind: str | None = None,
    on_exit: Callable[[Any], None] | None = None,
    companions: Sequence[Callable[[], Any]] = (),
) -> int:
    """The Jazzy spin pattern (ros2/demos talker): init, spin in try, destroy, try_shutdown.

    SIGINT and SIGTERM end the spin in order: the handler only sets a flag, which the loop checks
    between ``spin_once`` calls (within 0.1 s), so the callback running when the signal arrives
    finishes. (An exception raised from the handler lands wherever the interpreter happens to be:
    once inside the EventsExecutor's C++ loop, in an event handler's ``__exit__``, it left a
    recorder spinning at 100 % CPU for ever.) A second signal while spinning raises
    KeyboardInterrupt, to break out of a callback that does not return. ``on_exit(node)`` runs
    before the node is destroyed whatever ended the spin (used to zero motors, finish files),
    with further signals ignored. Returns the process exit code: ``node.exit_code`` if the node
    set one, else 0; 2, without spinning, when a parameter override is unknown
    (undeclared_overrides: a misspelt key in a --params file ran with the default, silently) or
    the node's sockets reach beyond loopback although the loopback DDS profile is set
    (check_network).

    ``companions``: makers of further nodes for this process, each made and spun on a thread and an
    executor of its own once the main node is up (one process shares one DDS participant: a
    writer sends one datagram to it, whatever number of its nodes read the topic). A companion
    that ends (refused to start: 2, failed: 1) ends the process with its code; when the process
    stops, the companions are stopped and destroyed (within COMPANION_STOP_S) before ``on_exit``.
    """
    import os

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    executor_kind = executor_kind or os.environ.get('BALLPLATE_EXECUTOR', 'events')
    if executor_kind not in ('single', 'events'):
        raise ValueError(f"BALLPLATE_EXECUTOR must be 'single' or 'events', got {executor_kind!r}")

    stop_signals: list[int] = []
    spinning = [True]

    def _request_stop(signum, frame):
        stop_signals.append(signum)
        if spinning[0] and len(stop_signals) > 1:
            raise KeyboardInterrupt

    # SIGUSR1 prints every thread's Python stack to the log, from C, so even a process stuck in
    # native code answers: the supervisor sends it to a node that did not exit after SIGTERM,
    # before killing it, so the log says where it hung
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    handled = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.getsignal(sig) for sig in handled}
    for sig in handled:
        signal.signal(sig, _request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    stop_companions = threading.Event()
    threads = [_Companion(make, executor_kind, stop_companions) for make in companions]
    try:
        node = make_node()
        _check_started(node)
        executor = _make_executor(executor_kind)
        executor.add_node(node)
        for thread in threads:
            thread.start()
        try:
            while (
                rclpy.ok()
                and not stop_signals
                and not getattr(node, 'done', False)
                and all(t.code is None for t in threads)
            ):
                executor.spin_once(timeout_sec=0.1)
        finally:
            spinning[0] = False
            executor.remove_node(node)
            # shutdown() detaches the node's entities now. remove_node alone only queues that
            # for a next spin that never comes: the EventsExecutor kept the subscriptions and
            # their QoS event handlers in use, destroy_node deferred them, and they were freed
            # when the executor was, after rclpy's shutdown, where a node hung at exit (in an
            # event handler's __exit__) about 1 run in 50
            executor.shutdown(timeout_sec=1.0)
        code = int(getattr(node, 'exit_code', 0) or 0)
    except RefusedToStart as exc:
        print(exc, file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = int(getattr(node, 'exit_code', 0) or 0) if node is not None else 0
    except Exception as exc:  # noqa: BLE001 - a node must end in a safe, visible state
        import traceback

        traceback.print_exc()
        print(f'fatal: {type(exc).__name__}: {exc}', flush=True)
        code = 1
    finally:
        spinning[0] = False
        stop_companions.set()
        for thread in threads:
            if thread.is_alive():
                thread.join(COMPANION_STOP_S)
            if thread.is_alive():
                print(f'error: a companion node did not stop within {COMPANION_STOP_S:g} s', flush=True)
                code = code or 1
            elif thread.code:
                code = code or thread.code
        if node is not None:
            if on_exit is not None:
                try:
                    on_exit(node)
                except Exception as exc:  # noqa: BLE001
                    print(f'error during shutdown: {exc}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    return code
