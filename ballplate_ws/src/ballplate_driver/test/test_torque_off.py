"""The torque_off tool without a serial port: its reading of the driver's parameter files, its
output line and exit codes, against a scripted bus."""

import pytest

from ballplate_driver import torque_off
from ballplate_driver.bus import BusError


class Bus:
    def __init__(self, config, torque=None, unreachable=(), fail_open=False):
        self.config = config
        self.motor_ids = config.motor_ids
        self.torque = dict(torque or {i: 1 for i in config.motor_ids})
        self.unreachable = set(unreachable)
        self.fail_open = fail_open
        self.is_open = False

    def open(self):
        if self.fail_open:
            raise BusError(f'cannot open {self.config.port}: No such file or directory')
        self.is_open = True

    def close(self):
        self.is_open = False

    def write_goal_currents(self, units):
        pass

    def torque_off(self, attempts=2):
        for i in self.motor_ids:
            if i not in self.unreachable:
                self.torque[i] = 0
        return []

    def read(self, dxl_id, name):
        assert name == 'torque_enable'
        if dxl_id in self.unreachable:
            raise BusError(f'read torque_enable(64) from ID {dxl_id}: There is no status packet!')
        return self.torque[dxl_id]


def write(path, text):
    path.write_text(text)
    return str(path)


def test_later_files_and_the_node_section_win_and_port_overrides(tmp_path):
    a = write(
        tmp_path / 'a.yaml',
        '/**:\n  ros__parameters:\n    port: /dev/wild\n    motor_ids: [3, 4]\n'
        'ballplate_driver:\n  ros__parameters:\n    port: /dev/a\n    baud_rate: 57600\n',
    )
    b = write(tmp_path / 'b.yaml', 'ballplate_driver:\n  ros__parameters:\n    port: /dev/b\n    rate: 100.0\n')
    seen = []

    def factory(config):
        seen.append(config)
        return Bus(config)

    code, line = torque_off.run(['--params-file', a, '--params-file', b], bus_factory=factory)
    assert (seen[0].port, seen[0].baud_rate, seen[0].motor_ids) == ('/dev/b', 57600, (3, 4))
    assert (code, line) == (0, 'torque off confirmed: IDs 3, 4 read back Torque Enable 0')
    torque_off.run(['--params-file', a, '--port', '/dev/cli'], bus_factory=factory)
    assert seen[1].port == '/dev/cli'


def test_unreachable_motor_is_not_confirmed(tmp_path):
    f = write(tmp_path / 'd.yaml', 'ballplate_driver:\n  ros__parameters:\n    port: /dev/x\n    bus_watchdog: 0.2\n')
    code, line = torque_off.run(['--params-file', f], bus_factory=lambda c: Bus(c, unreachable={2}))
    assert code == 3
    assert line.startswith('torque off NOT confirmed: ID 1 read back Torque Enable 0; ID 2 unknown: no valid reply')
    assert 'Bus Watchdog (200 ms, if the driver armed it)' in line
    code, line = torque_off.run(['--port', '/dev/gone'], bus_factory=lambda c: Bus(c, fail_open=True))
    assert code == 3 and 'IDs 1, 2 unknown: port /dev/gone cannot be opened' in line


@pytest.mark.parametrize(
    'text, expected',
    [
        ('ballplate_driver:\n  ros__parameters:\n    motor_ids: [1, 1]\n', 'motor_ids must be two different IDs'),
        ('ballplate_driver:\n  ros__parameters:\n    baud_rate: fast\n', 'baud_rate must be an integer'),
        ('ballplate_driver: [1, 2]\n', "section 'ballplate_driver' has no ros__parameters"),
        ('ballplate_driver:\n  ros__parameters: {port: [\n', 'is not valid YAML'),
    ],
)
def test_bad_configuration_exits_2_without_touching_the_bus(tmp_path, text, expected):
    f = write(tmp_path / 'bad.yaml', text)

    def factory(config):
        raise AssertionError('the bus must not be touched')

    code, line = torque_off.run(['--params-file', f], bus_factory=factory)
    assert code == 2 and line.startswith('torque off NOT confirmed: bad configuration, the bus was not touched: ')
    assert expected in line


def test_missing_file_and_bad_arguments_exit_2(tmp_path):
    code, line = torque_off.run(['--params-file', str(tmp_path / 'none.yaml')], bus_factory=None)
    assert code == 2 and 'cannot read' in line
    code, line = torque_off.run(['--bogus'], bus_factory=None)
    assert code == 2 and 'unrecognized arguments: --bogus' in line
    code, line = torque_off.run([], bus_factory=None)
    assert code == 2 and 'give --params-file' in line
