"""The parameter-file check (ballplate_common.param_check): the registry, the nearest name, files."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ballplate_common.param_check import REGISTRY_PATH, check_file, load_registry, main, nearest, undeclared

PACKAGES = Path(__file__).resolve().parents[2]
#: read by path (the vision node's camera_config, VirtualCamera), never given as --params-file: its
#: camera.* keys are a CameraConfig, not node parameters (docs/vision.md, "YAML schema")
NOT_PARAMETER_FILES = {'camera_default.yaml'}


@pytest.fixture()
def registry(tmp_path):
    path = tmp_path / 'names.json'
    path.write_text(
        json.dumps(
            {
                'nodes': {
                    'sim': ['duration', 'plant.m_b', 'realtime_stale_policy'],
                    'controller': ['controller.nn.eta', 'controller.nn.momentum', 'axis'],
                    'driver': ['port', 'baud_rate'],
                }
            }
        )
    )
    return load_registry(path)


def write(tmp_path, text, name='p.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_nearest_name_of_the_issues_misspellings():
    names = ['controller.nn.eta', 'controller.nn.momentum', 'duration', 'dt', 'controller.afl.poles']
    assert nearest('nn.etaa', names) == 'controller.nn.eta'  # a key without its namespace
    assert nearest('controller.nn.etaa', names) == 'controller.nn.eta'
    assert nearest('duraton', names) == 'duration'
    assert nearest('zzzzzz', names) is None


def test_undeclared_spares_names_of_other_nodes(registry):
    # a /** section gives the simulator the controller's keys: not an error for it
    assert undeclared(['controller.nn.eta', 'duration', 'use_sim_time'], {'duration', 'use_sim_time'}, registry) == []
    assert undeclared(['duraton', 'controller.nn.etaa'], {'duration'}, registry) == ['controller.nn.etaa', 'duraton']


def test_node_sections_are_checked_against_that_node(tmp_path, registry):
    path = write(
        tmp_path,
        'controller_x:\n  ros__parameters:\n    controller:\n      nn:\n        etaa: 0.5\n'
        '    port: /dev/ttyUSB0\n'
        'sim:\n  ros__parameters:\n    duraton: 3.0\n    duration: 3.0\n'
        'ballplate_driver:\n  ros__parameters:\n    port: /dev/ttyUSB1\n',
    )
    assert check_file(path, registry) == [
        f"{path}: unknown parameter 'controller.nn.etaa' for node controller_x (did you mean 'controller.nn.eta'?)",
        # a driver key is not the controller's, even though it is valid for another node
        f"{path}: unknown parameter 'port' for node controller_x",
        f"{path}: unknown parameter 'duraton' for node sim (did you mean 'duration'?)",
    ]


def test_wildcard_sections_are_checked_against_the_union(tmp_path, registry):
    path = write(
        tmp_path,
        '/**:\n  ros__parameters:\n    controller:\n      nn:\n        eta: 0.1\n'
        '    plant:\n      m_b: 0.05\n    duraton: 1.0\n',
    )
    assert check_file(path, registry) == [
        f"{path}: unknown parameter 'duraton' for any node (/** section) (did you mean 'duration'?)"
    ]


def test_unknown_node_and_malformed_files(tmp_path, registry):
    assert check_file(write(tmp_path, 'simm:\n  ros__parameters:\n    duration: 1.0\n'), registry) == [
        f"{tmp_path / 'p.yaml'}: unknown node 'simm' (did you mean 'sim'?)"
    ]
    assert 'no ros__parameters' in check_file(write(tmp_path, 'sim:\n  duration: 1.0\n'), registry)[0]
    assert 'cannot read' in check_file(write(tmp_path, 'sim: [\n'), registry)[0]
    assert 'cannot read' in check_file(tmp_path / 'missing.yaml', registry)[0]
    assert check_file(write(tmp_path, '/sim:\n  ros__parameters:\n    duration: 1.0\n'), registry) == []


def test_the_command_line_exit_codes_and_output(tmp_path, capsys):
    good = write(tmp_path, 'sim:\n  ros__parameters:\n    duration: 3.0\n', 'good.yaml')
    bad = write(tmp_path, 'sim:\n  ros__parameters:\n    duraton: 3.0\n', 'bad.yaml')
    assert main([str(good)]) == 0
    assert capsys.readouterr() == ('', '')
    assert main([str(good), str(bad)]) == 2
    assert capsys.readouterr().err == (
        f"param_check: error: {bad}: unknown parameter 'duraton' for node sim (did you mean 'duration'?)\n"
    )
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_common.param_check', str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "'duraton'" in proc.stderr


def test_the_repos_own_parameter_files_pass():
    files = sorted(p for p in PACKAGES.glob('*/*/config/*.yaml') if p.name not in NOT_PARAMETER_FILES)
    assert len(files) >= 6, files  # plant x3, controller x2, driver
    registry = load_registry()
    assert {problem for path in files for problem in check_file(path, registry)} == set()


def test_the_shipped_registry_names_every_node():
    registry = load_registry(REGISTRY_PATH)
    assert {'sim', 'reference', 'controller', 'recorder', 'driver', 'vision', 'emulated_plant'} <= set(registry)
    assert 'controller.nn.eta' in registry['controller'] and 'duration' in registry['sim']
