"""An exception in a callback ends the node in a safe, visible state with either executor.

rclpy's EventsExecutor was seen to hang on a callback exception when spun with spin(); the
nodes' spin pattern (ballplate_common.rosutil.run_node) spins with spin_once, so the exception
propagates: the on_exit hook (zero torque, finish the file) runs, the error is printed and the
process exits with code 1.
"""
import os
import random
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.integration

NODE = textwrap.dedent('''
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
''')


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_callback_exception_exits_visibly_and_runs_on_exit(executor):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(random.randint(10, 99)),
               BALLPLATE_EXECUTOR=executor)
    proc = subprocess.run([sys.executable, '-c', NODE], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert 'boom in a callback' in proc.stdout + proc.stderr
    assert 'on_exit ran: motors zeroed' in proc.stdout
