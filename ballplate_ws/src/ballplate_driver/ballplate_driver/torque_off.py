"""One-shot torque off with read-back, for when the driver process itself is gone (killed,
crashed) and nobody else may have turned the motors off.

    python -m ballplate_driver.torque_off --params-file driver.yaml [--params-file rig.yaml ...] [--port DEV]

Reads ``port``, ``baud_rate``, ``motor_ids`` (and ``usb_latency_ms``, ``bus_watchdog``) from the
same YAML files the driver node takes, sections ``/**`` and ``ballplate_driver`` (the node's own
section wins over ``/**`` within a file; later files win), ``--port`` over all of them; then opens
the bus, writes Goal Current 0 and Torque Enable 0 to every motor and reads Torque Enable(64)
back (``core.verify_torque_off``, the driver's own sequence). The output contract is the driver's:
one line on stderr starting ``torque off confirmed:`` or ``torque off NOT confirmed:``, exit code 0
(confirmed), 3 (not confirmed) or 2 (bad configuration, the bus was not touched).

Do not run it while a driver owns the port: two writers on one bus corrupt each other's packets.
No rclpy: it must work when the ROS graph is what failed.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from .core import EXIT_BAD_CONFIG, EXIT_NOT_CONFIRMED, EXIT_OK, DriverConfig, verify_torque_off, watchdog_note

NODE_SECTIONS = ('/**', 'ballplate_driver', '/ballplate_driver')  #: in increasing precedence
KEYS = ('port', 'baud_rate', 'motor_ids', 'usb_latency_ms', 'bus_watchdog')


class ConfigError(ValueError):
    pass


def load_parameters(files: Sequence[str]) -> dict[str, Any]:
    """The driver's parameters from ROS 2 YAML parameter files, as the node would get them."""
    import yaml

    merged: dict[str, Any] = {}
    for path in files:
        try:
            with open(path, encoding='utf-8') as f:
                doc = yaml.safe_load(f)
        except OSError as exc:
            raise ConfigError(f'cannot read {path}: {exc.strerror or exc}') from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f'{path} is not valid YAML: {exc}') from exc
        if doc is None:
            continue
        if not isinstance(doc, dict):
            raise ConfigError(f'{path}: expected a mapping of node names, got {type(doc).__name__}')
        for section in NODE_SECTIONS:
            body = doc.get(section)
            if body is None:
                continue
            params = body.get('ros__parameters') if isinstance(body, dict) else None
            if not isinstance(params, dict):
                raise ConfigError(f'{path}: section {section!r} has no ros__parameters mapping')
            merged.update({k: v for k, v in params.items() if k in KEYS})
    return merged


def config_from(params: dict[str, Any], port: str | None) -> DriverConfig:
    """A DriverConfig (defaults elsewhere) from the parameters; ConfigError names what is wrong."""
    defaults = DriverConfig()
    values = {k: params.get(k, getattr(defaults, k)) for k in KEYS}
    if port is not None:
        values['port'] = port
    if not isinstance(values['port'], str) or not values['port']:
        raise ConfigError(f'port must be a non-empty string, got {values["port"]!r}')
    ids = values['motor_ids']
    if not isinstance(ids, (list, tuple)) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
        raise ConfigError(f'motor_ids must be a list of integers, got {ids!r}')
    baud = values['baud_rate']
    if isinstance(baud, bool) or not isinstance(baud, int) or not 9600 <= baud <= 4_500_000:
        raise ConfigError(f'baud_rate must be an integer in 9600..4500000, got {baud!r}')
    for key in ('usb_latency_ms', 'bus_watchdog'):
        if isinstance(values[key], bool) or not isinstance(values[key], (int, float)):
            raise ConfigError(f'{key} must be a number, got {values[key]!r}')
    try:
        return DriverConfig(
            port=values['port'],
            baud_rate=baud,
            motor_ids=tuple(ids),
            usb_latency_ms=float(values['usb_latency_ms']),
            bus_watchdog=float(values['bus_watchdog']),
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # the contract allows one line: no usage block, exit code 2
        raise ConfigError(f'{message} (usage: torque_off --params-file FILE [--params-file FILE ...] [--port DEV])')


def run(argv: Sequence[str] | None = None, bus_factory=None) -> tuple[int, str]:
    """(exit code, the contract's line). ``bus_factory(config)`` replaces the real bus in tests."""
    parser = _Parser(prog='torque_off', description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--params-file',
        action='append',
        default=[],
        metavar='FILE',
        help='a ROS 2 parameter file the driver was started with (repeatable; later files win)',
    )
    parser.add_argument('--port', help='serial device; overrides the files')
    try:
        args = parser.parse_args(argv)
        if not args.params_file and args.port is None:
            raise ConfigError("give --params-file (the driver's parameter files) and/or --port")
        config = config_from(load_parameters(args.params_file), args.port)
    except ConfigError as exc:
        return EXIT_BAD_CONFIG, (
            f'torque off NOT confirmed: bad configuration, the bus was not touched: {exc}; '
            'the motors are in whatever state they were left in'
        )
    if bus_factory is None:
        from .bus import DynamixelBus

        def bus_factory(c):
            return DynamixelBus(c.port, c.baud_rate, c.motor_ids, c.usb_latency_ms)

    bus = bus_factory(config)
    try:
        report = verify_torque_off(bus, config.port)
    finally:
        bus.close()
    if report.confirmed:
        return EXIT_OK, report.line('')
    return EXIT_NOT_CONFIRMED, report.line(watchdog_note(config.bus_watchdog, certain=False))


def main(argv: Sequence[str] | None = None) -> int:
    code, line = run(argv)
    print(line, file=sys.stderr, flush=True)
    return code


if __name__ == '__main__':
    sys.exit(main())
