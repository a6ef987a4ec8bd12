"""Identification from recorded runs (ballplate_bringup.identification, .identify, .run_bag).

The model is checked against the simulator that made the data (its own integrator, 1 ms RK4 with
the exact lag), the data extraction against hand-made gaps, the uncertainty against the model's
exact symmetry, and the command line against bad input. The ground truth test (a plate drawn
away from the defaults, its parameters recovered) is tests/test_identify_truth.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from ballplate_bringup import identification as idf
from ballplate_bringup import identify as cli
from ballplate_bringup.experiment import run
from ballplate_bringup.run_bag import write_bag
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import get_scenario
from ballplate_record.bag import load_run

PAPER = PlantParams.paper()


def record(path, plant: PlantParams, scenario='excite', duration=8.0, edit=None, seed=0, leave_out=()):
    """A headless AFL run on `plant` written as the graph's bag; `edit(series)` changes it first."""
    sc = get_scenario(scenario).with_overrides(duration_s=duration)
    result = run(sc, 'afl', seed=seed, plant=plant)
    if edit is not None:
        edit(result.series)
    meta = {'scenario': scenario, 'controller': 'afl', 'seed': str(seed), 'duration': str(duration)}
    write_bag(path, result.series, meta, leave_out)
    return path


@pytest.fixture(scope='module')
def clean_lagged(tmp_path_factory):
    """A noise-free run on a plant with a lag, a torque scale and every friction on (no quantisation)."""
    plant = PAPER.replace(
        actuator_time_constant=0.005,
        torque_scale=0.9,
        rolling_resistance=0.01,
        joint_viscous_friction=0.002,
        joint_coulomb_friction=0.003,
        level_offset_x=0.01,
        level_offset_y=-0.012,
    )
    path = record(tmp_path_factory.mktemp('id') / 'clean.mcap', plant)
    return plant, idf.extract(load_run(path))


def test_the_lag_state_is_the_exact_first_order_response_to_held_commands():
    commands = np.array([[0.0, 0.2], [0.1, 0.2], [0.1, -0.3], [0.1, -0.3]])
    seg = idf.Segment(np.arange(5) * 0.01, np.zeros((5, 4)), np.zeros((5, 4)), commands, np.array([0.05, 0.0]))
    lag, a = idf.delivered_torque(seg, 0.004)
    np.testing.assert_allclose(a, math.exp(-0.01 / 0.004), rtol=1e-12)
    a = a[0]
    # by hand: L_0 = the command before; L_k+1 = c_k + (L_k - c_k) e^(-T/tc)
    expected = [np.array([0.05, 0.0])]
    for c in commands[:-1]:
        expected.append(c + (expected[-1] - c) * a)
    np.testing.assert_allclose(lag, np.array(expected), rtol=1e-12, atol=1e-15)


def test_the_model_predicts_the_simulators_own_data(clean_lagged):
    plant, data = clean_lagged
    assert not data.excluded[1:]  # at most the last instant (no ball after the end)
    problem = idf.Problem([data], plant, ('I_px',), smooth_hz=0.0)
    at_truth = float(np.sqrt(np.mean(problem.residual_of(plant) ** 2)))
    # the rows' own spread is 1: the model follows the simulator to a small fraction of it
    assert at_truth < 0.02
    # and a plate 10 % lighter, a lag 2 ms shorter or no torque scale are visibly worse
    for wrong in (
        plant.replace(I_px=0.9 * plant.I_px),
        plant.replace(actuator_time_constant=0.003),
        plant.replace(torque_scale=1.0),
    ):
        assert float(np.sqrt(np.mean(problem.residual_of(wrong) ** 2))) > 3 * at_truth


@pytest.mark.slow
def test_a_clean_run_gives_back_its_parameters(clean_lagged):
    plant, data = clean_lagged
    start = plant.replace(
        I_px=1.2 * plant.I_px,
        I_py=0.8 * plant.I_py,
        rolling_resistance=0.02,
        joint_coulomb_friction=0.0,
        level_offset_x=0.0,
        level_offset_y=0.0,
        actuator_time_constant=0.002,
        torque_scale=1.0,
    )
    free = (
        'I_px',
        'I_py',
        'torque_scale',
        'rolling_resistance',
        'joint_coulomb_friction',
        'level_offset_x',
        'level_offset_y',
        'actuator_time_constant',
    )
    result = idf.identify([data], start, free=free)
    assert set(result.free) == set(free)
    for name in free:
        truth = getattr(plant, name)
        assert getattr(result.params, name) == pytest.approx(truth, rel=0.03, abs=2e-4), name


@pytest.mark.slow
def test_the_mass_and_torque_scale_symmetry_is_found_and_named(clean_lagged):
    plant, data = clean_lagged
    free = ('m_b', 'I_b', 'I_px', 'I_py', 'I_pz', 'torque_scale', 'joint_viscous_friction', 'joint_coulomb_friction')
    result = idf.identify([data], plant.replace(m_b=0.08), free=free)
    # the plate rows are linear in the masses, inertias, joint friction and the torque scale, the
    # ball rows in m_b and I_b: scaling all together changes nothing, so one is held (the torque
    # scale, first in FIX_ORDER) and the reason names the others
    assert 'torque_scale' in result.fixed
    why = result.fixed['torque_scale']
    assert 'exact symmetry' in why
    for name in ('m_b', 'I_px', 'I_py'):
        assert name in why
    # held at the start's value, which is the truth's here: the others then come back, the ball's
    # mass from a start 20 % off included
    assert result.params.torque_scale == plant.torque_scale
    assert result.params.m_b == pytest.approx(plant.m_b, rel=0.03)
    assert result.params.I_px == pytest.approx(plant.I_px, rel=0.03)


def test_holes_and_excursions_are_left_out_and_said(tmp_path):
    def edit(series):
        t = series['t']
        hidden = (t >= 2.0) & (t < 2.5)
        series['ball_position'][hidden] = np.nan
        series['ball_velocity'][hidden] = np.nan
        far = (t >= 4.0) & (t < 4.2)
        series['ball_position'][far, 0] = 0.145

    data = idf.extract(load_run(record(tmp_path / 'holes.mcap', PAPER, edit=edit)))
    text = ' | '.join(data.excluded)
    assert 'ball lost' in text and '2.00-2.49 s' in text
    assert 'off the plate' in text and '4.00-4.19 s' in text
    # three segments: before the hole, between, after the excursion
    assert len(data.segments) == 3
    for seg in data.segments:
        assert np.all(np.abs(seg.states[:, 0]) < 0.14)
        assert not np.any((seg.t > 2.0) & (seg.t < 2.49))


def test_a_bag_without_commands_is_refused_by_name(tmp_path):
    path = record(tmp_path / 'no_commands.mcap', PAPER, duration=2.0, leave_out=('/plate/effort_command',))
    with pytest.raises(idf.IdentifyError, match=r'no messages on plate/effort_command \(the commands \(plate_x\)\)'):
        idf.extract(load_run(path))


def test_commands_that_are_not_numbers_leave_every_hold_out(tmp_path):
    path = tmp_path / 'nan_commands.mcap'
    record(path, PAPER, duration=2.0, edit=lambda s: s['tau'].__setitem__(slice(None), np.nan))
    with pytest.raises(idf.IdentifyError) as err:
        idf.extract(load_run(path))
    assert 'usable holds' in str(err.value) and 'no command recorded' in str(err.value)


def test_a_short_bag_is_refused_with_its_length(tmp_path):
    path = record(tmp_path / 'short.mcap', PAPER, duration=0.3)
    with pytest.raises(idf.IdentifyError, match=r'usable holds \(0\.\d s\); at least 50'):
        idf.extract(load_run(path))


def test_the_command_line_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / 'plant.yaml'
    not_a_bag = tmp_path / 'x.mcap'
    not_a_bag.write_text('not a bag')
    good = record(tmp_path / 'good.mcap', PAPER, duration=2.0)
    cases = [
        ([str(tmp_path / 'missing.mcap')], 'no such file'),
        ([str(not_a_bag)], 'x.mcap'),
        ([str(good), '--fix', 'm_b'], 'NAME=VALUE'),
        ([str(good), '--fix', 'mass=1'], "unknown parameter 'mass'"),
        ([str(good), '--fix', 'm_b=nan'], 'not finite'),
        ([str(good), '--params', 'I_px,inertia'], 'unknown inertia'),
        ([str(good), '--start', 'nowhere.yaml'], 'neither a named set'),
        ([str(good), '--fix', 'm_b=-1'], 'm_b'),
    ]
    for argv, message in cases:
        assert cli.main([*argv, '--out', str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert 'identify: error:' in err and message in err, (argv, err)
        assert 'Traceback' not in err
        assert not out.exists()


def test_the_command_line_writes_a_plant_file_the_simulator_reads(clean_lagged, tmp_path, capsys):
    plant, data = clean_lagged
    out = tmp_path / 'plant.yaml'
    start = tmp_path / 'start.yaml'
    wrong = plant.replace(I_px=1.3 * plant.I_px, I_py=0.7 * plant.I_py, level_offset_x=0.0, level_offset_y=0.0)
    start.write_text(yaml.safe_dump({'plant': wrong.to_mapping()}))
    code = cli.main(
        [data.source, '--params', 'I_px,I_py,level_offset_x,level_offset_y', '--start', str(start), '--out', str(out)]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert 'I_px' in printed and 'std error' in printed
    read = PlantParams.from_yaml(out)
    assert read.I_px == pytest.approx(plant.I_px, rel=0.05)
    assert read.level_offset_x == pytest.approx(plant.level_offset_x, abs=1e-3)
    # every line says where its value came from
    lines = [line for line in out.read_text().splitlines() if line.startswith('      ')]
    assert len(lines) == len(PlantParams.__dataclass_fields__)
    assert all('#' in line for line in lines)
    assert yaml.safe_load(out.read_text())['/**']['ros__parameters']['plant']['I_px'] == read.I_px
    report = json.loads((tmp_path / 'plant.report.json').read_text())
    assert report['identified'] == ['I_px', 'I_py', 'level_offset_x', 'level_offset_y']
    assert report['not_identified']['m_b'].startswith('not asked')


def test_a_fit_that_diverges_exits_1_and_writes_nothing(clean_lagged, tmp_path, capsys, monkeypatch):
    _, data = clean_lagged
    # a model that cannot follow the data anywhere: every candidate's residual is not finite
    # (Problem.residual turns that into its 1e3 sentinel, as for a candidate PlantParams refuses)
    monkeypatch.setattr(idf.Problem, 'residual_of', lambda self, params: np.full((self.rows, 4), np.nan))
    out = tmp_path / 'plant.yaml'
    assert cli.main([data.source, '--params', 'I_px', '--out', str(out)]) == 1
    err = capsys.readouterr().err
    assert 'identify: error: the fit diverged' in err and 'nothing written' in err
    assert 'Traceback' not in err
    assert not out.exists() and not (tmp_path / 'plant.report.json').exists()


def test_the_chain_model_is_the_simulators_motor_chain():
    """chain_torque (vectorised) against the integrator's own chain (Actuation, one command at a
    time) over commands that cross the dead band, the rounding and the current limit."""
    from ballplate_sim.integrator import PlantSim

    rng = np.random.default_rng(4)
    plant = PlantParams.named('hardware')
    commands = np.concatenate((rng.uniform(-0.1, 0.1, (200, 2)), rng.uniform(-12.0, 12.0, (20, 2)), np.zeros((1, 2))))
    states = np.zeros((commands.shape[0], 4))
    states[:, 2:] = rng.uniform(-0.2, 0.2, (commands.shape[0], 2))
    got = idf.chain_torque(commands, states, plant)
    for c, s, g in zip(commands, states, got, strict=True):
        sim = PlantSim(plant.replace(actuator_time_constant=0.0), q0=s)
        sim.step(c)
        np.testing.assert_allclose(g, sim.tau_applied, rtol=1e-12, atol=1e-15)
    # the saturation, then the current's rounding: up to half a register unit beyond the limit
    assert np.all(np.abs(got) <= plant.torque_limit + 0.01)
    # without the chain: the saturation only
    np.testing.assert_array_equal(
        idf.chain_torque(commands, states, PAPER.replace(torque_limit=5.0)), np.clip(commands, -5, 5)
    )


def test_metadata_it_cannot_rerun_skips_the_closed_loop_check_and_says_so(tmp_path, capsys):
    fit = record(tmp_path / 'fit.mcap', PAPER, duration=3.0)
    held_out = tmp_path / 'held_out.mcap'
    result = run(get_scenario('circle').with_overrides(duration_s=2.0), 'afl', plant=PAPER)
    write_bag(held_out, result.series, {'scenario': 'circle', 'controller': 'afl', 'radius': 'wide'})
    argv = [str(fit), '--params', 'level_offset_x', '--start', 'paper', '--validate', str(held_out), '--json']
    assert cli.main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    entry = report['validation'][0]
    assert 'closed-loop check skipped' in entry['closed_loop']
    assert entry['prediction_rms_mm_identified'] > 0.0  # the open-loop check still ran
