"""docs/viewer_layout.json, the Foxglove layout of docs/viewer.md, names only what the graph and the
viewer serve: every topic a panel reads exists, and every array index into a JointState is the
field the panel's label says (interfaces.INTERNALS_NAMES, the joint order, REFERENCE_NAMES)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from ballplate_bringup import graphs, viewer_node
from ballplate_common import interfaces as itf

REPO = Path(__file__).resolve().parents[1]
LAYOUT = REPO / 'docs' / 'viewer_layout.json'
SCRIPT_OUTPUT = '/studio_script/tracking_error'


def layout() -> dict:
    return json.loads(LAYOUT.read_text())


def served() -> set[str]:
    """Every topic a simulated graph with the viewer has, and the viewer's own channels."""
    topics = set()
    for camera in graphs.CAMERA_MODES:
        g = graphs.sim_graph('/out', camera=camera, view='steer', realtime=True)
        topics |= set(g.topics())
    return topics | {viewer_node.SCENE_CHANNEL, viewer_node.TRANSFORMS_CHANNEL, viewer_node.DETECTION_CHANNEL}


def panel_paths(config: dict) -> list[tuple[str, str]]:
    """(label, message path) of each plot line."""
    return [(p.get('label', ''), p['value']) for p in config.get('paths', [])]


def test_every_panel_reads_a_served_topic():
    data, topics = layout(), served()
    used = []
    for panel, config in data['configById'].items():
        for _, path in panel_paths(config):
            used.append((panel, re.match(r'(/[\w/]+)', path).group(1)))
        for key in ('topicToRender', 'topicName'):
            if key in config:
                used.append((panel, config[key]))
        image = config.get('imageMode', {})
        used += [(panel, t) for key, t in image.items() if key != 'annotations']
        used += [(panel, t) for t in image.get('annotations', {})]
        used += [(panel, t) for t in config.get('topics', {})]
    assert used
    missing = [(panel, t) for panel, t in used if t not in topics | {SCRIPT_OUTPUT}]
    assert not missing, missing
    # the user script reads served topics and writes the one the error plot reads
    script = data['userNodes']['tracking-error']['sourceCode']
    inputs = json.loads(re.search(r'inputs = (\[.*?\]);', script).group(1))
    assert set(inputs) <= topics and f'output = "{SCRIPT_OUTPUT}"' in script


def test_array_indices_are_the_labelled_fields():
    names = {
        '/controller/x/internals': itf.INTERNALS_NAMES,
        '/controller/y/internals': itf.INTERNALS_NAMES,
        '/plate/joint_states': (itf.JOINT_X, itf.JOINT_Y),
        '/reference/x': itf.REFERENCE_NAMES,
        '/reference/y': itf.REFERENCE_NAMES,
    }
    wanted = {'tau_afl': 'tau_AFL', 'tau_nn': 'tau_NN', 'kp': 'Kp', 'ki': 'Ki', 'kd': 'Kd', 'd0': '_d'}
    checked = 0
    for config in layout()['configById'].values():
        for label, path in panel_paths(config):
            match = re.fullmatch(r'(/[\w/]+)\.position\[(\d+)\]', path)
            if not match:
                continue
            field = names[match.group(1)][int(match.group(2))]
            assert wanted.get(field, field) in label, (label, path, field)
            checked += 1
    assert checked >= 14


def test_the_issue_s_panels_are_there():
    kinds = {panel.split('!')[0] for panel in layout()['configById']}
    assert {'3D', 'Plot', 'Image', 'DiagnosticSummary', 'Publish'} <= kinds
    titles = ' '.join(c.get('title', '') for c in layout()['configById'].values())
    for what in ('x against', 'y against', 'tracking error', 'plate angles', 'torques', 'Kp, Ki, Kd'):
        assert what in titles
    # the camera image with the detection drawn on it
    image = layout()['configById']['Image!camera']['imageMode']
    assert image['imageTopic'] == '/' + itf.TOPIC_IMAGE
    assert image['annotations'] == {viewer_node.DETECTION_CHANNEL: {'visible': True}}
    publish = layout()['configById']['Publish!goal']
    assert publish['datatype'] == 'geometry_msgs/msg/PointStamped'
    assert set(json.loads(publish['value'])['point']) == {'x', 'y', 'z'}
    # every panel of configById is placed in the layout tree, and only those
    placed = re.findall(r'"(\w+![\w-]+)"', json.dumps(layout()['layout']))
    assert sorted(placed) == sorted(layout()['configById'])
