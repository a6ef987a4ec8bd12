"""The front of scripts/sim.sh and scripts/hw.sh: their options, checked once, and the graph they
choose (ballplate_bringup.graphs), printed for bash.

    python -m ballplate_bringup.graph_cli sim [--scenario S] [--controller C] [--duration S]
        [--realtime] [--profile P] [--plant-params FILE] [--design-params FILE] [--seed N]
        [--params FILE] [--out DIR] [--dry-run]
        [--camera|--camera-open-loop [--camera-config FILE] [--record-images]] [--view|--view-steer]
        [TRAJECTORY OPTIONS]
    python -m ballplate_bringup.graph_cli hw [--scenario S] [--controller C] [--duration S]
        [--seed N] [--params FILE] [--out DIR] [--dry-run] [--port DEV] [--camera-device DEV]
        [--emulated [--profile P] [--plant-params FILE]] [--design-params FILE] [--view|--view-steer]
        [TRAJECTORY OPTIONS]

The trajectory options are the headless runner's (ballplate_bringup.experiment: --target X Y,
--transition, --radius, --omega, --size, --side, --period, those the scenario takes), passed to
the reference node as its parameters. Bad options, names (scenario, controller, profile), files
or devices, another scenario's trajectory option or a path that leaves the plate: one line
``sim.sh: error: ...`` on stderr, exit 2, nothing created. Otherwise it creates DIR/logs, writes
the files the graph's nodes read (hw: DIR/driver_port.yaml) and prints, one per line:

* ``@KEY|WORDS``: a fact of the run for the script (out, scenario, duration, dry_run, title;
  view; hw: emulated, port, registers, driver_files), bash reads it as the array ``run_KEY``;
* ``NAME|PACKAGE|EXECUTABLE|ARGS``: a node, in start order, its ROS arguments.

WORDS and ARGS are shell words quoted by shlex.quote: bash rebuilds exactly these words with
``eval "array=($ARGS)"`` (quoting leaves nothing to expand), so paths with spaces and values
such as ``axis:='x'`` or ``topics:=[...]`` arrive as typed (scripts/lib/supervise.sh, bp_graph).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import stat
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from ballplate_bringup import graphs
from ballplate_bringup.experiment import add_trajectory_options, trajectory_overrides
from ballplate_common.scenarios import SCENARIOS, get_scenario
from ballplate_control.trajectories import scenario_trajectory

PROGS = {'sim': 'sim.sh', 'hw': 'hw.sh'}


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, as the scripts always wrote them
        raise UsageError(message)


def _parser(family: str) -> argparse.ArgumentParser:
    ap = _Parser(prog=PROGS[family], add_help=False, allow_abbrev=False)
    ap.add_argument('--scenario', default='circle')
    ap.add_argument('--controller', default='aflnn')
    ap.add_argument('--duration', default='')
    ap.add_argument('--seed', default='0')
    ap.add_argument('--params', default='')
    ap.add_argument('--out', default='')
    ap.add_argument('--dry-run', action='store_true')
    ap.add_argument('--profile', default=None)
    ap.add_argument('--plant-params', default='')
    ap.add_argument('--design-params', default='')
    ap.add_argument('--view', action='store_const', const='watch', dest='view', default='')
    ap.add_argument('--view-steer', action='store_const', const='steer', dest='view')
    if family == 'sim':
        ap.add_argument('--realtime', action='store_true')
        ap.add_argument('--camera', action='store_const', const='loop', dest='camera', default='')
        ap.add_argument('--camera-open-loop', action='store_const', const='open-loop', dest='camera')
        ap.add_argument('--camera-config', default='')
        ap.add_argument('--record-images', action='store_true')
    else:
        ap.add_argument('--port', default=None)
        ap.add_argument('--camera-device', default=None)
        ap.add_argument('--emulated', action='store_true')
    add_trajectory_options(ap)
    return ap


def trajectory_options(opts: argparse.Namespace) -> dict:
    """The scenario's trajectory options given, checked as the runner checks them: the path is
    built here, so that one off the plate is an error before anything starts."""
    graphs.choose('scenario', opts.scenario, tuple(SCENARIOS))
    scenario = get_scenario(opts.scenario)
    try:
        given = trajectory_overrides(opts, scenario)
        scenario_trajectory(scenario.with_overrides(**given))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return given


def _file(path: str, what: str) -> str:
    """An existing file's absolute path (the nodes run elsewhere than the caller's directory)."""
    if not path:
        return ''
    if not Path(path).is_file():
        raise UsageError(f"{what} '{path}' not found")
    return str(Path(path).absolute())


def _plant_file(path: str, option: str) -> str:
    """A plant YAML (ballplate_common.params format) that PlantParams reads, absolute; '' if none.
    An unknown or out-of-range key is an error before anything starts."""
    if not path:
        return ''
    path = _file(path, f'{option} file')
    from ballplate_common.params import PlantParams

    try:
        PlantParams.from_yaml(path)
    except (ValueError, TypeError, OSError) as exc:
        raise UsageError(f'{option} {path}: {exc}') from None
    return path


def check_params_file(path: str) -> list[str]:
    """Unknown keys in a --params file, as param_check prints them (nothing has started yet)."""
    from ballplate_common.param_check import check_file, load_registry

    return [f'param_check: error: {problem}' for problem in check_file(Path(path), load_registry())]


def check_devices(port: str, camera_device: str) -> list[str]:
    """The hardware: a missing or unreadable U2D2 or camera is an error before anything starts;
    returns the warnings."""
    if not os.path.exists(port):
        raise UsageError(
            f"serial port '{port}' not found: is the U2D2 plugged in and powered? (ls -l "
            '/dev/ttyUSB* /dev/serial/by-id/); choose it with --port, or use --emulated'
        )
    if not stat.S_ISCHR(os.stat(port).st_mode):
        raise UsageError(f"'{port}' is not a character device (a serial port)")
    if not os.access(port, os.R_OK | os.W_OK):
        raise UsageError(
            f"no read/write permission on '{port}': add yourself to group dialout "
            '(sudo usermod -aG dialout $USER, log in again)'
        )
    warnings = []
    timer = Path('/sys/bus/usb-serial/devices') / os.path.basename(os.path.realpath(port)) / 'latency_timer'
    try:
        ms = int(timer.read_text().strip())
    except (OSError, ValueError):
        ms = 0
    if ms > 1:
        warnings.append(
            f'warning: the FTDI latency_timer of {port} is {ms} ms (it delays every reply); '
            f'set it to 1: echo 1 | sudo tee {timer}'
        )
    camera = f'/dev/video{camera_device}' if re.fullmatch(r'[0-9]+', camera_device) else camera_device
    if not os.path.exists(camera):
        raise UsageError(
            f"camera device '{camera}' not found: is the USB camera plugged in? (ls -l "
            '/dev/video*; v4l2-ctl --list-devices); choose it with --camera-device'
        )
    if not os.access(camera, os.R_OK | os.W_OK):
        raise UsageError(f"no read/write permission on '{camera}': add yourself to group video")
    return warnings


def _default_out(name: str) -> str:
    repo = Path(os.environ.get('BALLPLATE_REPO') or Path(__file__).resolve().parents[3])
    return str(repo / 'out' / f'{name}-{time.strftime("%Y%m%d-%H%M%S")}')


def _driver_config() -> str:
    """The installed driver.yaml (scripts/env.sh exports BALLPLATE_WS), '' where there is none."""
    path = (
        Path(os.environ.get('BALLPLATE_WS', '')) / 'install/ballplate_driver/share/ballplate_driver/config/driver.yaml'
    )
    return str(path) if os.environ.get('BALLPLATE_WS') and path.is_file() else ''


def build(family: str, argv: Sequence[str], env: Mapping[str, str] | None = None):
    """(graph, facts, notes) of a script's options (``env``: the environment, default os.environ);
    UsageError/GraphError for bad ones."""
    environ = os.environ if env is None else env
    opts, unknown = _parser(family).parse_known_args(argv)
    if unknown:
        raise UsageError(f"unknown option '{unknown[0]}' ({PROGS[family]} --help lists them)")
    if not re.fullmatch(r'[0-9]+', opts.seed):
        raise UsageError('--seed must be a non-negative integer')
    census = environ.get('BALLPLATE_EXPECTED_NODES', '1') == '1'
    params = _file(opts.params, 'parameter file')
    plant_params = _plant_file(opts.plant_params, '--plant-params')
    design_params = _plant_file(opts.design_params, '--design-params')
    notes: list[str] = []
    common = dict(
        scenario=opts.scenario,
        controller=opts.controller,
        seed=int(opts.seed),
        duration=opts.duration,
        params=params,
        census=census,
        trajectory=trajectory_options(opts),
        plant_params=plant_params,
        design_params=design_params,
    )
    if family == 'sim':
        camera_config = _file(opts.camera_config, 'camera config') if opts.camera else opts.camera_config
        profile = opts.profile or 'ideal'
        out = str(Path(opts.out or _default_out(f'{opts.scenario}-{opts.controller}-{profile}')).absolute())
        graph = graphs.sim_graph(
            out,
            profile=profile,
            realtime=opts.realtime,
            camera=opts.camera,
            camera_config=camera_config,
            record_images=opts.record_images,
            view=opts.view,
            **common,
        )
        title = (
            f'{opts.scenario} / {opts.controller} / {profile}, {graph.duration} s '
            + ('real-time' if opts.realtime else 'lockstep')
            + {'': '', 'loop': ', camera in the loop', 'open-loop': ', camera open loop'}[opts.camera]
            + {'': '', 'watch': ', viewer', 'steer': ', viewer (clients may steer)'}[opts.view]
        )
        facts = {}
    else:
        port = opts.port or '/dev/ttyUSB0'
        camera_device = opts.camera_device or '/dev/video0'
        run_profile = f'emulated-{opts.profile or "ideal"}' if opts.emulated else 'hardware'
        out = str(Path(opts.out or _default_out(f'hw-{opts.scenario}-{opts.controller}-{run_profile}')).absolute())
        graph = graphs.hw_graph(
            out,
            emulated=opts.emulated,
            profile=opts.profile,
            port=port,
            camera_device=camera_device,
            driver_config=_driver_config(),
            view=opts.view,
            **common,
        )
        if opts.emulated and (opts.port or opts.camera_device):
            notes.append("note: --emulated uses the emulator's pty and no camera; --port/--camera-device are ignored")
        if not opts.emulated and not opts.dry_run:
            notes += check_devices(port, camera_device)
        emulated = (
            (f' (emulated: XM430 emulator on a pty + simulated plate, profile {opts.profile or "ideal"})')
            if opts.emulated
            else ''
        )
        title = (
            f'hardware run{emulated}, {opts.scenario} / {opts.controller}, {graph.duration} s real-time'
            + {'': '', 'watch': ', viewer', 'steer': ', viewer (clients may steer)'}[opts.view]
        )
        driver = graph.node('driver')
        facts = {
            'emulated': ['1' if opts.emulated else '0'],
            'port': [f'{out}/{graphs.EMULATOR_PTY}' if opts.emulated else port],
            'registers': [f'{out}/{graphs.EMULATOR_REGISTERS}'],
            'driver_files': [w for f in driver.params_files for w in ('--params-file', f)],
        }
    if params:
        problems = check_params_file(params)
        if problems:
            raise UsageError(
                '\n'.join(problems) + f"\n{PROGS[family]}: error: '{params}' was not accepted "
                '(above); nothing was started'
            )
    facts = {
        'out': [out],
        'scenario': [opts.scenario],
        'duration': [graph.duration],
        'dry_run': ['1' if opts.dry_run else '0'],
        'title': [title],
        'lead': [graph.lead],
        'view': [opts.view],
        **facts,
    }
    return graph, facts, notes


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in PROGS:
        print(f'usage: python -m ballplate_bringup.graph_cli {{{",".join(PROGS)}}} OPTION...', file=sys.stderr)
        return 2
    family, prog = argv[0], PROGS[argv[0]]
    try:
        graph, facts, notes = build(family, argv[1:])
    except (UsageError, graphs.GraphError) as exc:
        text = str(exc)
        # a message that already names its origin (param_check's lines) is printed as it is
        print(text if text.startswith('param_check:') else f'{prog}: error: {text}', file=sys.stderr)
        return 2
    for note in notes:
        print(f'{prog}: {note}', file=sys.stderr)
    out = Path(facts['out'][0])
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    for path, text in graph.files:
        Path(path).write_text(text)
    lines = [f'@{key}|' + ' '.join(shlex.quote(w) for w in words) for key, words in facts.items()]
    lines += graphs.table(graph, shlex.quote)
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
