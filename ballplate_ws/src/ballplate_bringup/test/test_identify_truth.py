"""Issue 15's ground truth test: a plate drawn away from the defaults (every identifiable parameter
within +-30 %, friction and offsets on, the hardware profile's camera noise, delay and motor
chain), a 60 s excite run and a held-out circle recorded from it as the graph records them; the
identification, told only the ball's mass and radius (a user weighs and measures the ball),
recovers every parameter it calls identified within 10 % or 3 standard errors, names the rest,
and the held-out run simulated again on the identified plate follows the recorded one to 1 mm.

bench/bench_identify.py runs the same on more draws (docs/identification.md).
"""

from __future__ import annotations

import json

import pytest

from ballplate_bringup import identify as cli
from ballplate_bringup.identification import PARAMETERS, drawn_plant
from ballplate_bringup.run_bag import record_run
from ballplate_common.params import PlantParams

pytestmark = pytest.mark.slow


def test_a_drawn_plate_is_identified_from_its_bags(tmp_path, capsys):
    truth = drawn_plant(15)
    excite = record_run(tmp_path / 'excite.mcap', truth, 'excite', seed=1)
    circle = record_run(tmp_path / 'circle.mcap', truth, 'circle-slow', seed=2)
    out = tmp_path / 'plant.yaml'
    argv = [excite, '--fix', f'm_b={truth.m_b!r}', '--fix', f'r={truth.r!r}', '--validate', circle]
    assert cli.main([*argv, '--out', str(out), '--json']) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    identified = PlantParams.from_yaml(out)
    rows = {row['name']: row for row in report['parameters']}
    for name in report['identified']:
        value, se, true = rows[name]['value'], rows[name]['std_error'], getattr(truth, name)
        assert value == pytest.approx(getattr(identified, name), rel=1e-5)  # the file says what the report says
        assert abs(value - true) <= max(0.1 * abs(true), 3 * se), (name, value, se, true)
    # what an excite run must determine, and the rest named with a reason
    assert {
        'I_b',
        'I_px',
        'I_py',
        'torque_scale',
        'rolling_resistance',
        'joint_coulomb_friction',
        'level_offset_x',
        'level_offset_y',
        'actuator_time_constant',
    } <= set(report['identified'])
    for name in set(PARAMETERS) - set(report['identified']):
        assert report['not_identified'][name], name
    assert 'I_pz' in report['not_identified']  # only the cross-coupling terms see it
    held_out = report['validation'][0]
    assert held_out['closed_loop_against'] == 'ground_truth/ball/state'
    assert held_out['closed_loop_rms_mm_identified'] <= 1.0
    assert held_out['closed_loop_rms_mm_identified'] < 0.2 * held_out['closed_loop_rms_mm_start']
    assert held_out['prediction_rms_mm_identified'] < 0.5 * held_out['prediction_rms_mm_start']
