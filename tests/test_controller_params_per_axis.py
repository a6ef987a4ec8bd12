"""One params file gives controller_x and controller_y different controller values.

The controller nodes are one per axis; a section named after a node (``controller_x:``) applies to
that node only and wins over the ``/**`` section every node reads, whatever their order in the
file (docs/controller.md, "Per-axis values"). Real node processes (DDS on loopback), each built and
asked for the configuration it runs.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration

PARAMS = """\
{first}
/**:
  ros__parameters:
    controller:
      nn:
        eta: 0.0
{second}
"""
X = """\
controller_x:
  ros__parameters:
    controller:
      pretrain:
        gains: [0.0, 1.0, 0.5]
"""
Y = """\
controller_y:
  ros__parameters:
    controller:
      pretrain:
        gains: [0.0, 1.0, 0.8]
      nn:
        eta: 0.3
"""
PROBE = """
import sys
import rclpy
from ballplate_control.controller_node import ControllerNode
rclpy.init(args=sys.argv)
node = ControllerNode()
config = node.law.config
print('CONFIG', node.get_name(), node.law.axis, config.nn.eta, *config.pretrain.gains)
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.parametrize('order', ['axes-after-wildcard', 'axes-before-wildcard'])
def test_a_params_file_gives_each_axis_its_values(tmp_path, order):
    after = order == 'axes-after-wildcard'
    text = PARAMS.format(first='' if after else X + Y, second=X + Y if after else '')
    params = tmp_path / 'params.yaml'
    params.write_text(text)
    seen = {}
    for axis in ('x', 'y'):
        # axis:='x' quoted: a bare y is YAML's true
        argv = ['--ros-args', '-r', f'__node:=controller_{axis}', '-p', f"axis:='{axis}'", '--params-file', str(params)]
        proc = subprocess.run(
            [sys.executable, '-c', PROBE, *argv], env=graph_env(), capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith('CONFIG ')]
        name, law_axis, *values = line.split()[1:]
        seen[name] = (law_axis, [float(v) for v in values])
    # x: eta from /**, its own start gains; y: its own eta over /**'s, its own start gains
    assert seen == {'controller_x': ('x', [0.0, 0.0, 1.0, 0.5]), 'controller_y': ('y', [0.3, 0.0, 1.0, 0.8])}
