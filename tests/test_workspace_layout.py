"""The workspace is what colcon and ``ros2 run`` expect of ament_python packages."""

import configparser
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / 'ballplate_ws' / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').exists())


def test_expected_packages_exist():
    for name in ('ballplate_sim', 'ballplate_control', 'ballplate_vision', 'ballplate_driver'):
        assert name in PACKAGES


@pytest.mark.parametrize('name', PACKAGES)
def test_package_is_ament_python_format3(name):
    root = ET.parse(SRC / name / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == name
    assert root.find('export/build_type').text == 'ament_python'
    assert (SRC / name / 'resource' / name).is_file()
    assert (SRC / name / name / '__init__.py').is_file()


@pytest.mark.parametrize('name', PACKAGES)
def test_executables_install_to_lib_pkg(name):
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(SRC / name / 'setup.cfg')
    assert cfg['install']['install_scripts'] == f'$base/lib/{name}'
    assert cfg['develop']['script_dir'] == f'$base/lib/{name}'


@pytest.mark.parametrize('name', PACKAGES)
def test_package_imports_from_the_environment(name):
    module = __import__(name)
    # Imported from the workspace sources, not a stray copy elsewhere.
    assert Path(module.__file__).resolve().is_relative_to(SRC / name)
