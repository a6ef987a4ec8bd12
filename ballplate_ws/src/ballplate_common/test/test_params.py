"""Reading the project's YAML parameter files: one section reader, one unknown-name check."""

import pytest
import yaml

from ballplate_common.camera_model import CameraConfig
from ballplate_common.params import PlantParams, check_fields, read_section


def test_a_section_is_read_from_a_ros_parameters_file_or_a_bare_mapping(tmp_path):
    ros = tmp_path / 'ros.yaml'
    ros.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'plant': {'m_b': 0.05}, 'camera': {'fx': 300.0}}}}))
    bare = tmp_path / 'bare.yaml'
    bare.write_text('camera:\n  fx: 301.0\n  width: 64\n')
    assert read_section(ros, 'plant') == {'m_b': 0.05}
    assert read_section(bare, 'camera') == {'fx': 301.0, 'width': 64}
    with pytest.raises(ValueError, match=r'bare.yaml: no "plant" parameters'):
        read_section(bare, 'plant')
    # the one file serves both readers
    assert PlantParams.from_yaml(ros).m_b == 0.05
    assert CameraConfig.from_yaml(ros).fx == 300.0 and CameraConfig.from_yaml(bare).width == 64


def test_unknown_names_are_named_with_the_known_ones():
    with pytest.raises(ValueError, match=r'unknown camera parameter\(s\): fxx, zoom; known: cx, cy, distortion'):
        CameraConfig.from_mapping({'fxx': 1.0, 'zoom': 2, 'fy': 300.0})
    with pytest.raises(ValueError, match=r'unknown plant parameter\(s\): mb;'):
        PlantParams.from_mapping({'mb': 0.1})
    check_fields(CameraConfig, {'fx': 1.0, 'tvec': (0, 0, 1)}, 'camera')  # all known: no error
