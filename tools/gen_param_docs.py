#!/usr/bin/env python3
"""Write docs/parameters.md from the parameters every node really declares.

    python tools/gen_param_docs.py            # (re)write docs/parameters.md and the registry
    python tools/gen_param_docs.py --check    # exit 1 if either is out of date
    python tools/gen_param_docs.py --json     # the collected parameters as JSON, to stdout

The registry, ballplate_common/config/parameter_names.json, lists every node's parameter names
(the documented nodes and REGISTRY_ONLY ones): rosutil.run_node and ballplate_common.param_check
take a parameter no node declares for a misspelling (issue 11 item 4a).

Each node class is instantiated in this process (rclpy, one node at a time, never spun), with
only the overrides it needs to start without hardware (the recorder's output file in a temporary
directory, the driver's port on an emulated XM430 bus); the declared default of every parameter
is captured at declaration, so an override does not show as the default. Name, type, default,
range, read-only and the description come from the node's ParameterDescriptors. DDS stays on
loopback in a domain of its own (ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_DOMAIN_ID).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import json
import os
import random
import sys
import tempfile
from pathlib import Path
from unittest import mock

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / 'docs' / 'parameters.md'
REGISTRY = REPO / 'ballplate_ws' / 'src' / 'ballplate_common' / 'ballplate_common' / 'config' / 'parameter_names.json'

#: executable -> (package, module, class, overrides needing a run-time value)
NODES = {
    'sim': ('ballplate_sim', 'ballplate_sim.sim_node', 'SimNode', {}),
    'reference': ('ballplate_control', 'ballplate_control.reference_node', 'ReferenceNode', {}),
    'controller': ('ballplate_control', 'ballplate_control.controller_node', 'ControllerNode', {}),
    'recorder': ('ballplate_record', 'ballplate_record.recorder_node', 'Recorder', {'output': '{tmp}/params.mcap'}),
    'driver': ('ballplate_driver', 'ballplate_driver.driver_node', 'DriverNode', {'port': '{port}'}),
    'vision': ('ballplate_vision', 'ballplate_vision.vision_node', 'VisionNode', {}),
    'emulated_plant': (
        'ballplate_bringup',
        'ballplate_bringup.emulated_plant',
        'EmulatedPlantNode',
        {'port_link': '{tmp}/ttyXM430'},
    ),  # the test rig of scripts/hw.sh --emulated
    # the Foxglove bridge of scripts/sim.sh --view, on a free port (8765 may be a running viewer's)
    'viewer': ('ballplate_bringup', 'ballplate_bringup.viewer_node', 'ViewerNode', {'port': '0'}),
}
#: overrides above that only keep the run here harmless (the parameter has a usable default)
NOT_REQUIRED = {('viewer', 'port')}
#: nodes in the registry but not in docs/parameters.md (same layout as NODES; none at present)
REGISTRY_ONLY: dict = {}
#: declared by rclpy on every node; documented once
COMMON = ('use_sim_time',)
#: console scripts that are tools, not nodes (no parameters of their own)
NOT_NODES = {
    'experiment',
    'analyze',
    'calibrate',
    'xm430_emulator',
    'report',
    'replay',
}  # a node, but configured by its command line (no ROS parameters)
NOT_NODES |= {'torque_off'}  # ballplate_driver's one-shot torque-off tool, no ROS (docs/hardware.md)
NOT_NODES |= {'sweep'}  # ballplate_bringup's study tool, configured by its spec (docs/sweeps.md)
NOT_NODES |= {'observers'}  # the recorder and viewer nodes in one process: their parameters are theirs


def _type_name(value) -> str:
    from rclpy.parameter import Parameter

    return Parameter.Type.from_parameter_value(value).name.lower()


def _fmt(value) -> str:
    if isinstance(value, str):
        return "`''`" if value == '' else f'`{value}`'
    if isinstance(value, bool):
        return f'`{str(value).lower()}`'
    if isinstance(value, (list, tuple)):
        return '`[' + ', '.join(_fmt(v).strip('`') for v in value) + ']`'
    if isinstance(value, float):
        return f'`{value!r}`'
    return f'`{value}`'


def _range(descriptor) -> str:
    for rng in list(descriptor.floating_point_range) + list(descriptor.integer_range):
        text = f'[{rng.from_value:g}, {rng.to_value:g}]'
        return text + (f' step {rng.step:g}' if rng.step else '')
    return ''


def collect_node(executable: str, tmp: str, port: str) -> dict:
    """{parameter: {type, default, range, read_only, description}} of one node."""
    import rclpy
    from rclpy.node import Node

    package, module, cls_name, overrides = {**NODES, **REGISTRY_ONLY}[executable]
    cls = getattr(importlib.import_module(module), cls_name)
    defaults: dict[str, object] = {}
    original = Node.declare_parameters

    def capture(self, namespace, parameters, ignore_override=False):
        for entry in parameters:
            name = f'{namespace}.{entry[0]}' if namespace else entry[0]
            if len(entry) > 1:
                defaults.setdefault(name, entry[1])
        return original(self, namespace, parameters, ignore_override)

    args = ['--ros-args']
    for name, value in overrides.items():
        args += ['-p', f'{name}:={value.format(tmp=tmp, port=port)}']
    rclpy.init(args=args)
    try:
        # capture sees each default as declared (get_parameter gives the overridden value)
        with mock.patch.object(Node, 'declare_parameters', capture):
            node = cls()
            try:
                out = {}
                for name in sorted(node._parameters):
                    if name in COMMON:
                        continue
                    descriptor = node.describe_parameter(name)
                    value = defaults.get(name, node.get_parameter(name).value)
                    from rclpy.parameter import Parameter

                    param_type = (
                        Parameter.Type.from_parameter_value(value).name.lower()
                        if not isinstance(value, Parameter.Type)
                        else value.name.lower()
                    )
                    out[name] = {
                        'type': param_type,
                        'default': value if not isinstance(value, Parameter.Type) else None,
                        'range': _range(descriptor),
                        'read_only': bool(descriptor.read_only),
                        'description': ' '.join(descriptor.description.split()),
                        'required': name in overrides and (executable, name) not in NOT_REQUIRED,
                    }
                return {'package': package, 'module': module, 'class': cls_name, 'parameters': out}
            finally:
                if hasattr(node, 'finish'):
                    node.finish()  # the emulated plant's bus thread
                node.destroy_node()
    finally:
        rclpy.try_shutdown()


def collect() -> dict:
    from ballplate_common.testing import loopback_dds_vars

    for name, value in loopback_dds_vars().items():
        os.environ.setdefault(name, value)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(10, 99)))
    from ballplate_driver.emulator import EmulatedBus

    nodes = {}
    with tempfile.TemporaryDirectory() as tmp, EmulatedBus() as bus:
        for executable in {**NODES, **REGISTRY_ONLY}:
            # rclpy loggers print the nodes' start-up lines; keep stdout for --json
            with contextlib.redirect_stdout(sys.stderr):
                nodes[executable] = collect_node(executable, tmp, bus.port)
    return nodes


def render_registry(nodes: dict) -> str:
    """The registry: {nodes: {executable: [parameter names]}} (rclpy's use_sim_time left out)."""
    data = {
        'generated_by': 'tools/gen_param_docs.py; do not edit',
        'nodes': {name: sorted(info['parameters']) for name, info in sorted(nodes.items())},
    }
    return json.dumps(data, indent=1) + '\n'


def _cell(text: str) -> str:
    return text.replace('|', '\\|')


def render(nodes: dict) -> str:
    lines = [
        '# Node parameters',
        '',
        '<!-- Generated by tools/gen_param_docs.py from the parameters the nodes declare; do not edit.',
        '     Regenerate: python tools/gen_param_docs.py (CI checks it with --check). -->',
        '',
        'Every node also has `use_sim_time` (bool, default `false`; rclpy declares it). Set a',
        'parameter with `--ros-args -p name:=value` or a YAML file (`--params-file`); read-only',
        'parameters are read once at start-up. Ranges are enforced by rclpy; "One of:" lists are',
        'enforced by the node.',
        '',
    ]
    for executable, info in nodes.items():
        if executable in REGISTRY_ONLY:
            continue
        lines += [
            f'## `{executable}`',
            '',
            f'`ros2 run {info["package"]} {executable}` — `{info["module"]}.{info["class"]}`, '
            f'{len(info["parameters"])} parameters.',
            '',
            '| parameter | type | default | range | read-only | description |',
            '|---|---|---|---|---|---|',
        ]
        for name, p in info['parameters'].items():
            default = _fmt(p['default']) if p['default'] is not None else '(none)'
            if p['required']:
                default += ' (required)'
            lines.append(
                f'| `{name}` | {p["type"]} | {_cell(default)} | {p["range"]} | '
                f'{"yes" if p["read_only"] else ""} | {_cell(p["description"])} |'
            )
        lines.append('')
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = ap.add_mutually_exclusive_group()
    group.add_argument('--check', action='store_true', help=f'fail if {DOC.relative_to(REPO)} is stale')
    group.add_argument('--json', action='store_true', help='print the collected parameters as JSON')
    ap.add_argument('--output', type=Path, default=DOC)
    ap.add_argument('--registry', type=Path, default=REGISTRY)
    opts = ap.parse_args(argv)
    nodes = collect()
    if opts.json:
        print(json.dumps(nodes, default=str))
        return 0
    outputs = {opts.output: render(nodes), opts.registry: render_registry(nodes)}
    if opts.check:
        stale = 0
        for path, text in outputs.items():
            current = path.read_text() if path.exists() else ''
            if current != text:
                diff = difflib.unified_diff(
                    current.splitlines(), text.splitlines(), str(path), 'generated', lineterm='', n=0
                )
                print('\n'.join(list(diff)[:40]), file=sys.stderr)
                print(f'error: {path} is out of date: run python tools/gen_param_docs.py', file=sys.stderr)
                stale += 1
        return 1 if stale else 0
    for path, text in outputs.items():
        path.write_text(text)
        print(f'wrote {path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
