"""The bound controller (issue 14): the full model's inverse dynamics along the reference, checked
against the simulator's plant, and its closed-loop accuracy on the ideal plant."""

import math

import numpy as np
import pytest

from ballplate_bringup import experiment, graphs
from ballplate_bringup.experiment import main, plant_accelerations, run
from ballplate_common.dynamics import accelerations
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import get_scenario
from ballplate_control.inverse_dynamics import solve
from ballplate_control.trajectories import make_trajectory
from ballplate_sim.integrator import PlantSim

#: Table 2 with every dissipative effect the inverse must include (rolling resistance, joint
#: friction, a levelling offset): the forward model's terms, not only the rigid body's
FRICTION = PlantParams.paper().replace(
    rolling_resistance=0.002, joint_viscous_friction=0.01, joint_coulomb_friction=0.005, level_offset_x=0.01
)


@pytest.mark.parametrize('params', [PlantParams.paper(), FRICTION, PlantParams.named('hardware')])
def test_batched_accelerations_are_the_simulators(params):
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.1, 0.1, (50, 4))
    qd = rng.uniform(-0.5, 0.5, (50, 4))
    tau = rng.uniform(-0.05, 0.05, (50, 2))
    batched = plant_accelerations(params)(q, qd, tau)
    for i in range(50):
        assert batched[i] == pytest.approx(accelerations(q[i], qd[i], tau[i], params), rel=1e-12, abs=1e-12)


def _open_loop(inverse_of: PlantParams, plant: PlantParams, duration: float = 1.0, dt: float = 2.5e-4) -> np.ndarray:
    """|p - p_d| over `duration` of the plant started on the reference, driven by the inverse's
    torques (each plant step holds the inverse's mean over it): no feedback at all."""
    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    inv = solve(traj, plant_accelerations(inverse_of), duration)
    s0, ref0 = inv.state(0.0), traj.sample(0.0)
    sim = PlantSim(plant, dt=dt, q0=(ref0[0, 0], ref0[1, 0], s0[0], s0[1]), qd0=(ref0[0, 1], ref0[1, 1], s0[2], s0[3]))
    errors = []
    for k in range(int(round(duration / dt))):
        t = k * dt
        errors.append(math.hypot(*(sim.q[:2] - traj.sample(t)[:, 0])))
        sim.step(inv.hold_torque(t, dt))
    return np.array(errors)


@pytest.mark.parametrize('params, bound_m', [(PlantParams.paper(), 5e-6), (FRICTION, 2e-5)])
def test_the_inverses_torques_drive_the_plant_along_the_reference_open_loop(params, bound_m):
    # The fast circle (a ball at 0.36 m/s on a plate tilted 0.28 rad), 1 s with no feedback:
    # the zero dynamics are a saddle (exp(23.6 t)), so any error in the torques or the initial
    # state would grow. Measured: 2.0 um (paper), 8.8 um (with friction and offset) after 1 s.
    errors = _open_loop(params, params)
    assert errors.max() < bound_m
    # the same torques built for a ball 10 % heavier leave the reference at once
    wrong = _open_loop(params.replace(m_b=1.1 * params.m_b), params)
    assert wrong.max() > 100 * bound_m


def test_bound_tracks_the_fast_circle_to_microns_and_the_holds_mean_beats_the_instant():
    # Issue 14: 0.002 mm RMS with the hold's mean, 0.043 mm sampled at the hold's start (ideal
    # plant, 10 ms). Measured here: 0.00194 mm and 0.0433 mm tracking, 0.00163 / 0.0361 mm
    # radial; AFL alone 13.59 / 5.73 mm. The periodic angles 0.279 / 0.262 rad, torques 0.018 N m.
    mean = run(get_scenario('circle'), 'bound')
    sampled = run(get_scenario('circle'), 'bound', feedforward_hold='sample').metrics
    m = mean.metrics
    assert m['diverged'] is False and m['controller'] == 'bound'
    assert m['rms_tracking_m'] < 1e-5 and m['rms_radial_m'] < 1e-5
    assert sampled['rms_tracking_m'] > 10 * m['rms_tracking_m']
    s = mean.series
    steady = s['t'] >= 10.0
    assert np.max(np.abs(s['plate_angle'][steady]), axis=0) == pytest.approx([0.279, 0.262], abs=2e-3)
    assert np.max(np.abs(s['tau'][steady])) == pytest.approx(0.018, abs=1e-3)


def test_the_hold_errs_as_its_square():
    # what is left is the zero-order hold's: halving the period quarters the error (measured on
    # circle-slow, 16 s: 13.0 um at 10 ms, 3.25 um at 5 ms), so the inverse itself is exact
    scenario = get_scenario('circle-slow').with_overrides(duration_s=16.0, steady_state_from_s=6.0)
    coarse = run(scenario, 'bound', control_period=0.01).metrics['rms_tracking_m']
    fine = run(scenario, 'bound', control_period=0.005).metrics['rms_tracking_m']
    assert fine / coarse == pytest.approx(0.25, abs=0.03)


def test_bound_on_the_command_line(capsys):
    assert main(['circle', '--controller', 'bound', '--duration', '1', '--quiet', '--json']) == 0
    assert '"controller": "bound"' in capsys.readouterr().out.strip().splitlines()[-1]
    assert 'bound' in experiment.build_parser().format_help()


def test_the_node_graphs_refuse_bound_naming_the_modes_they_run():
    # bound is given the true plant, which no node has: sim.sh and hw.sh take the node's modes only
    for build in (graphs.sim_graph, graphs.hw_graph):
        with pytest.raises(graphs.GraphError, match=r"unknown controller 'bound' \(afl, aflnn, adaptive\)"):
            build('/runs/one', scenario='circle', controller='bound')
    # adaptive runs in the lockstep graph only
    with pytest.raises(graphs.GraphError, match='lockstep only'):
        graphs.hw_graph('/runs/one', scenario='circle', controller='adaptive')
    with pytest.raises(graphs.GraphError, match='lockstep only'):
        graphs.sim_graph('/runs/one', scenario='circle', controller='adaptive', realtime=True)
    lockstep = graphs.sim_graph('/runs/one', scenario='wander', controller='adaptive', trajectory={'path_seed': 7.0})
    args = dict(lockstep.node('controller_x').params)
    assert (args['mode'], args['scenario'], args['path_seed'], args['duration']) == (
        'adaptive',
        'wander',
        '7.0',
        '30.0',
    )
