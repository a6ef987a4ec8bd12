"""An exception in a callback ends the node in a safe, visible state with either executor, and
a signal ends it in order.

rclpy's EventsExecutor was seen to hang on a callback exception when spun with spin(); the
nodes' spin pattern (ballplate_common.rosutil.run_node) spins with spin_once, so the exception
propagates: the on_exit hook (zero torque, finish the file) runs, the error is printed and the
process exits with code 1. A SIGINT/SIGTERM handler that raised KeyboardInterrupt once left a
recorder spinning at 100 % CPU (the exception landed inside the EventsExecutor's C++ loop); the
handler now only asks the spin loop to stop, so the callback running at the signal finishes.
"""

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration

NODE = textwrap.dedent("""
    import sys
    from rclpy.node import Node
    from ballplate_common.rosutil import run_node

    class Faulty(Node):
        def __init__(self):
            super().__init__('faulty')
            self.create_timer(0.2, self.tick)

        def tick(self):
            raise RuntimeError('boom in a callback')

    sys.exit(run_node(Faulty, on_exit=lambda node: print('on_exit ran: motors zeroed', flush=True)))
""")


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_callback_exception_exits_visibly_and_runs_on_exit(executor):
    # a claimed domain: a random one of 10-99 could be one a script or graph_env holds (a foreign
    # node then ends that run)
    env = graph_env(BALLPLATE_EXECUTOR=executor)
    proc = subprocess.run([sys.executable, '-c', NODE], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert 'boom in a callback' in proc.stdout + proc.stderr
    assert 'on_exit ran: motors zeroed' in proc.stdout


SLOW = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from ballplate_common.rosutil import run_node

    class Slow(Node):
        def __init__(self, forever):
            super().__init__('slow')
            self.forever = forever
            self.timer = self.create_timer(0.05, self.tick)

        def tick(self):
            self.timer.cancel()
            print('callback started', flush=True)
            for _ in range(10 ** 6 if self.forever else 10):     # 1 s, or for ever
                time.sleep(0.1)
            print('callback finished', flush=True)

    forever = sys.argv[1] == 'forever'
    sys.exit(run_node(lambda: Slow(forever), on_exit=lambda node: print('on_exit ran', flush=True)))
""")


def _start_slow(executor, mode):
    env = graph_env(BALLPLATE_EXECUTOR=executor, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-c', SLOW, mode], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    proc.domain_claim = env.claim  # held while the node runs (the lock is not inherited)
    assert proc.stdout.readline().strip() == 'callback started', proc.stderr.read() if proc.poll() is not None else ''
    return proc


@pytest.mark.parametrize('executor', ['single', 'events'])
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_a_signal_lets_the_running_callback_finish_then_runs_on_exit(executor, sig):
    proc = _start_slow(executor, 'once')
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert out.splitlines() == ['callback finished', 'on_exit ran'], (out, err)
    assert 'Traceback' not in err, err


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_a_second_signal_breaks_a_callback_that_does_not_return(executor):
    proc = _start_slow(executor, 'forever')
    proc.send_signal(signal.SIGTERM)
    time.sleep(1.0)
    assert proc.poll() is None, 'one signal must not interrupt a running callback'
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert out.splitlines() == ['on_exit ran'], (out, err)


WEDGED = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from ballplate_common.rosutil import run_node

    def wedged_exit_hook(node):
        print('exit hook entered', flush=True)
        time.sleep(3600)

    class Idle(Node):
        def __init__(self):
            super().__init__('idle')
            print('spinning', flush=True)

    sys.exit(run_node(Idle, on_exit=wedged_exit_hook))
""")

SUPERVISE = textwrap.dedent("""
    set -u
    source "$REPO/scripts/env.sh"
    bp_script=test-supervise bp_out="$OUT"
    source "$REPO/scripts/lib/supervise.sh"
    mkdir -p "$OUT/logs"
    bp_start wedged "$BALLPLATE_PYTHON" -u -c "$WEDGED"
    for _ in $(seq 200); do grep -q spinning "$OUT/logs/wedged.log" && break; sleep 0.1; done
    bp_stop
    echo "status ${bp_rc[wedged]}"
""")


def test_a_node_wedged_at_exit_is_killed_and_its_stack_is_printed(tmp_path):
    # the supervisor's answer to a node that does not exit: name it, dump its Python stacks
    # (SIGUSR1, faulthandler, registered by run_node) into its log and the script's output, kill it
    from pathlib import Path

    env = graph_env(REPO=str(Path(__file__).resolve().parents[1]), OUT=str(tmp_path), WEDGED=WEDGED)
    proc = subprocess.run(['bash', '-c', SUPERVISE], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'status 137' in proc.stdout, (proc.stdout, proc.stderr)
    assert 'error: wedged did not exit 5 s after SIGTERM' in proc.stderr, proc.stderr
    stack_lines = [line for line in proc.stderr.splitlines() if line.startswith('  wedged | ')]
    assert any('in wedged_exit_hook' in line for line in stack_lines), proc.stderr
    assert 'in wedged_exit_hook' in (tmp_path / 'logs' / 'wedged.log').read_text()


TEARDOWN = textwrap.dedent("""
    import sys
    from rclpy.node import Node
    from std_msgs.msg import String
    from ballplate_common.rosutil import run_node

    class Listener(Node):
        def __init__(self):
            super().__init__('listener')
            self.sub = self.create_subscription(String, 'chatter', lambda msg: None, 10)
            self.pub = self.create_publisher(String, 'chatter', 10)
            self.ticks = 0
            self.create_timer(0.02, self.tick)

        def tick(self):
            self.pub.publish(String(data='x'))
            self.ticks += 1
            self.done = self.ticks >= 10

        def destroy_node(self):
            handles = [self.sub.handle] + [h._EventHandler__event for h in self.sub.event_handlers]
            super().destroy_node()
            # an rcl pointer of 0: destroyed now, not deferred because an executor holds it in use
            print('alive after destroy_node:', sum(h.pointer != 0 for h in handles), 'of', len(handles), flush=True)

    sys.exit(run_node(Listener))
""")


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_the_executor_lets_go_of_the_node_before_it_is_destroyed(executor):
    # a subscription (and its QoS event handlers) the executor still held when the node was
    # destroyed outlived rclpy's shutdown; freeing it with the executor hung nodes at exit
    env = graph_env(BALLPLATE_EXECUTOR=executor)
    proc = subprocess.run([sys.executable, '-c', TEARDOWN], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert 'alive after destroy_node: 0 of 3' in proc.stdout, (proc.stdout, proc.stderr)


COMPANIONS = textwrap.dedent("""
    import sys, threading
    from rclpy.node import Node
    from ballplate_common.rosutil import RefusedToStart, run_node

    mode = sys.argv[1]

    class Main(Node):
        def __init__(self):
            super().__init__('main_node')

    class Companion(Node):
        def __init__(self):
            if mode == 'refuse':
                raise RefusedToStart('companion: error: port 8765 in use')
            super().__init__('companion')
            self.ticks = 0
            self.create_timer(0.05, self.tick)

        def tick(self):
            self.ticks += 1
            if self.ticks == 3:
                names = sorted(n for n, _ in self.get_node_names_and_namespaces())
                print(f'ticking on {threading.current_thread().name}; nodes seen {names}', flush=True)
            if mode == 'fail' and self.ticks == 5:
                raise RuntimeError('boom in the companion')

        def destroy_node(self):
            print('companion destroyed', flush=True)
            super().destroy_node()

    sys.exit(run_node(Main, companions=[Companion], on_exit=lambda node: print('on_exit ran', flush=True)))
""")


def _companions(mode: str) -> subprocess.Popen:
    env = graph_env(PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-c', COMPANIONS, mode], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    proc.domain_claim = env.claim  # held while the nodes run
    return proc


def test_a_companion_runs_on_its_own_thread_and_stops_before_on_exit():
    """run_node's companions (the viewer beside the recorder): spun on a thread of their own in
    the same process; on SIGTERM destroyed before the main node's on_exit (the recorder's file is
    finished last), exit 0."""
    proc = _companions('run')
    first = proc.stdout.readline().strip()
    assert first.startswith('ticking on companion'), (first, proc.stderr.read() if proc.poll() is not None else '')
    assert "'companion'" in first and "'main_node'" in first  # one process, both nodes in the graph
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert out.splitlines() == ['companion destroyed', 'on_exit ran'], (out, err)


@pytest.mark.parametrize('mode, code, text', [('refuse', 2, 'port 8765 in use'), ('fail', 1, 'boom in the companion')])
def test_a_companion_that_cannot_start_or_fails_ends_the_process_with_its_code(mode, code, text):
    """A viewer that cannot serve (its port in use: 2) or fails (1) ends its host's process with
    that code, visibly, and the host's on_exit still runs (the recorder's file finished)."""
    proc = _companions(mode)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == code, (out, err)
    assert text in out + err
    assert out.splitlines()[-1] == 'on_exit ran', (out, err)
