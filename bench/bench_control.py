"""Cost of one control step (AFL + NN forward + back-propagation + weight update), both axes.

    python bench/bench_control.py [--steps 20000]

Prints p50/p90/p99/max in microseconds over the steps for: both axes in mode 'aflnn' (the
target: p99 <= 100 us for the pair), both axes in mode 'adaptive' (issue 14's target: p99 <= 200
us; and apart, the seconds of one fit and one re-solve of its table, which run at a fit's instant
only), one axis in 'aflnn', one axis in 'afl', and the NN part
alone in the plain-Python implementation used by ballplate_control next to an equivalent numpy
implementation (to show why the controller uses plain floats for a 3-5-3 net).

    python bench/bench_control.py --study

instead runs the x-axis controller on the simplified model of eq. 17 (written out below, RK4,
10 ms zero-order hold) and prints, for both momentum readings and both Jacobian modes, what the
NN did: signs produced by eq. 44, final gains, steady-state error. The figures in
docs/controller.md come from it.
"""

from __future__ import annotations

import argparse
import gc
import math
import time

import numpy as np

from ballplate_common.params import PlantParams
from ballplate_control.axis_controller import AxisConfig, AxisController
from ballplate_control.nnpid import PidNetwork, momentum_step
from ballplate_control.trajectories import make_trajectory

DT = 0.01


def percentiles(ns: list) -> str:
    us = np.asarray(ns, dtype=float) / 1e3
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f'p50 {p50:7.1f} us   p90 {p90:7.1f} us   p99 {p99:7.1f} us   max {us.max():8.1f} us'


def inputs(steps: int) -> list:
    """A plausible state sequence: the ball near a 6 rad/s circle, plate angles to match."""
    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    rows = []
    for n in range(steps):
        t = n * DT
        ref = traj.sample(t)
        err = 0.002 * math.sin(0.7 * t)
        rows.append(
            (
                t,
                ref[0, 0] + err,
                ref[0, 1],
                0.3 * math.sin(6 * t),
                1.8 * math.cos(6 * t),
                ref[0],
                ref[1, 0] - err,
                ref[1, 1],
                -0.3 * math.cos(6 * t),
                1.8 * math.sin(6 * t),
                ref[1],
            )
        )
    return rows


def bench_pair(rows: list, mode: str) -> list:
    design = PlantParams.paper()
    cfg = AxisConfig.from_mapping({'nn.activation_delay': 0.0})
    cx = AxisController('x', mode, cfg, design, seed=0)
    cy = AxisController('y', mode, cfg, design, seed=1)
    clock = time.perf_counter_ns
    out = []
    for t, x, xd, ty, tyd, rx, y, yd, tx, txd, ry in rows:
        t0 = clock()
        cx.update(t, x, xd, ty, tyd, rx)
        cy.update(t, y, yd, tx, txd, ry)
        out.append(clock() - t0)
    assert not cx.diverged and not cy.diverged, (cx.divergence_reason, cy.divergence_reason)
    return out


def bench_single(rows: list, mode: str) -> list:
    ctrl = AxisController('x', mode, AxisConfig.from_mapping({'nn.activation_delay': 0.0}), PlantParams.paper(), seed=0)
    clock = time.perf_counter_ns
    out = []
    for t, x, xd, ty, tyd, rx, *_ in rows:
        t0 = clock()
        ctrl.update(t, x, xd, ty, tyd, rx)
        out.append(clock() - t0)
    return out


def bench_adaptive_pair(rows: list) -> tuple[list, dict]:
    """Mode adaptive, both axes: the law's step on its table (AFL + the feedforward's lookup) and
    the sample log's appends, over a 20 s circle repeated; and, apart, what a fit costs (the
    equation-error fit on adaptive.window of data and the warm-started re-solve), which a node
    would run off the control thread."""
    from ballplate_bringup.experiment import plant_accelerations
    from ballplate_control.adaptive import AdaptiveFeedforward
    from ballplate_control.model_fit import fit_factors

    design = PlantParams.paper()
    cfg = AxisConfig()
    period_rows = int(round(20.0 / DT)) + 1
    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    learner = AdaptiveFeedforward(traj, design, cfg.adaptive, DT, period_rows, plant_accelerations)
    clock = time.perf_counter_ns
    out = []
    cycle = rows[:period_rows]
    for i in range(len(rows)):
        t, x, xd, ty, tyd, rx, y, yd, tx, txd, ry = cycle[i % period_rows]
        if i % period_rows == 0:  # the circle again: fresh laws (time may not go backwards), log
            learner.log = type(learner.log)(period_rows)
            cx = AxisController('x', 'adaptive', cfg, design, seed=0, feedforward=learner.table)
            cy = AxisController('y', 'adaptive', cfg, design, seed=1, feedforward=learner.table)
        t0 = clock()
        learner.observe((x, y, tx, ty), (xd, yd, txd, tyd))
        a = cx.update(t, x, xd, ty, tyd, rx)
        b = cy.update(t, y, yd, tx, txd, ry)
        learner.command((b.tau, a.tau))
        out.append(clock() - t0)
    n = int(round(cfg.adaptive.window / DT))
    states, rates, commands = learner.log.window(n)
    costs: dict[str, float] = {}
    started = time.perf_counter()
    fit_factors(plant_accelerations, design, states, rates, commands, DT, horizon=cfg.adaptive.horizon)
    costs['fit'] = time.perf_counter() - started
    started = time.perf_counter()
    from ballplate_control.inverse_dynamics import solve_table

    solve_table(traj, plant_accelerations(design.replace(m_b=1.01 * design.m_b)), DT, period_rows)
    costs['re-solve, cold'] = time.perf_counter() - started
    started = time.perf_counter()
    solve_table(
        traj, plant_accelerations(design.replace(m_b=1.01 * design.m_b)), DT, period_rows, initial=learner.inverse
    )
    costs['re-solve, warm'] = time.perf_counter() - started
    return out, costs


def bench_nn_python(rows: list) -> list:
    net = PidNetwork(seed=0)
    memory = [0.0] * len(net.params)
    clock = time.perf_counter_ns
    out = []
    ie = 0.0
    for _t, x, xd, _, _, rx, *_ in rows:
        e, de = rx[0] - x, rx[1] - xd
        ie += e * DT
        t0 = clock()
        net.forward(e, ie, de)
        g = -e
        grads = net.backprop([g * e, g * ie, g * de])
        momentum_step(net.params, grads, memory, 0.3, 0.6, 'classic')
        out.append(clock() - t0)
    return out


def bench_nn_numpy(rows: list) -> list:
    """The same forward/backward/update with small numpy arrays."""
    rng = np.random.default_rng(0)
    W1, b1 = rng.uniform(-0.5, 0.5, (5, 3)), rng.uniform(-0.5, 0.5, 5)
    W2, b2 = rng.uniform(-0.5, 0.5, (3, 5)), rng.uniform(-0.5, 0.5, 3)
    mem = [np.zeros_like(a) for a in (W1, b1, W2, b2)]
    clock = time.perf_counter_ns
    out = []
    ie = 0.0
    for _t, x, xd, _, _, rx, *_ in rows:
        e, de = rx[0] - x, rx[1] - xd
        ie += e * DT
        t0 = clock()
        s = np.array((e, ie, de))
        h = np.tanh(W1 @ s + b1)
        _phi = W2 @ h + b2
        d = -e * np.array((e, ie, de))
        gW2 = np.outer(d, h)
        dj = (d @ W2) * (1.0 - h * h)
        gW1 = np.outer(dj, s)
        for m, g, a in zip(mem, (gW1, dj, gW2, d), (W1, b1, W2, b2), strict=True):
            m *= 0.6
            m -= 0.3 * g
            a += m
        out.append(clock() - t0)
    return out


def simplified_x_plant(design: PlantParams, disturbance: float):
    """Eq. 17 (x axis) with an extra constant torque on the plate (a stand-in for model error)."""
    m, r, Ib, Ip, g = design.m_b, design.r, design.I_b, design.I_py, design.g
    A = 1.0 / (m + Ib / r**2)

    def rhs(s, tau):
        x, xd, th, thd = s
        xdd = A * (m * x * thd**2 + m * g * math.sin(th))
        thdd = (tau + disturbance - 2 * m * x * xd * thd + m * g * x * math.cos(th) + m * g * r * math.sin(th)) / (
            m * x * x + Ib + Ip
        )
        return np.array([xd, xdd, thd, thdd])

    return rhs


def study_run(cfg: AxisConfig, mode: str, traj, seconds: float, disturbance: float) -> dict:
    design = PlantParams.paper()
    ctrl = AxisController('x', mode, cfg, design, seed=0)
    rhs = simplified_x_plant(design, disturbance)
    s = np.zeros(4)
    h = DT / 5
    errors, outs = [], []
    for n in range(int(round(seconds / DT))):
        t = n * DT
        out = ctrl.update(t, s[0], s[1], s[2], s[3], traj.sample(t)[0])
        outs.append(out)
        for _ in range(5):
            k1 = rhs(s, out.tau)
            k2 = rhs(s + h / 2 * k1, out.tau)
            k3 = rhs(s + h / 2 * k2, out.tau)
            k4 = rhs(s + h * k3, out.tau)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        errors.append(traj.sample(t + DT)[0, 0] - s[0])
    tail = np.asarray(errors[-int(3.0 / DT) :])
    counts = ctrl.jacobian_counts
    return {
        'rms_last_3s_mm': 1e3 * float(np.sqrt(np.mean(tail**2))),
        'final_mm': 1e3 * errors[-1],
        'gains': (outs[-1].kp, outs[-1].ki, outs[-1].kd),
        'plus': counts[1.0],
        'minus': counts[-1.0],
        'zero': counts[0.0],
        'message': outs[-1].message,
    }


def study() -> None:
    cases = [
        ('stabilise (0.1 m step), 0.02 N m disturbance, 20 s', make_trajectory('fixed', x=0.1, y=-0.1), 20.0, 0.02),
        (
            'circle R 0.06 m, 6 rad/s, no disturbance, 10 s',
            make_trajectory('circle', radius=0.06, omega=6.0),
            10.0,
            0.0,
        ),
        (
            'circle R 0.06 m, 6 rad/s, 0.02 N m disturbance, 10 s',
            make_trajectory('circle', radius=0.06, omega=6.0),
            10.0,
            0.02,
        ),
    ]
    for title, traj, seconds, dist in cases:
        print(title)
        base = study_run(AxisConfig(), 'afl', traj, seconds, dist)
        print(f'  {"afl":28s} rms(last 3 s) {base["rms_last_3s_mm"]:8.3f} mm  final {base["final_mm"]:8.3f} mm')
        for rule in ('paper', 'classic'):
            for jac in ('eq44', 'constant'):
                cfg = AxisConfig.from_mapping({'nn.momentum_rule': rule, 'jacobian.mode': jac})
                r = study_run(cfg, 'aflnn', traj, seconds, dist)
                kp, ki, kd = r['gains']
                print(
                    f'  aflnn {rule:8s} {jac:9s}     rms(last 3 s) {r["rms_last_3s_mm"]:8.3f} mm  '
                    f'final {r["final_mm"]:8.3f} mm  Kp {kp:7.3f} Ki {ki:7.3f} Kd {kd:6.3f}  '
                    f'eq.44 signs +{r["plus"]} -{r["minus"]} 0:{r["zero"]}  {r["message"]}'
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=20000)
    parser.add_argument('--study', action='store_true', help='NN behaviour study instead of timing')
    args = parser.parse_args()
    if args.study:
        study()
        return
    if args.steps < 10000:
        parser.error('use at least 10000 steps for a p99')
    rows = inputs(args.steps + 500)
    gc.disable()  # a control loop would not want collector pauses either; report both
    try:
        results = [
            ('both axes, aflnn  (target p99 <= 100 us)', bench_pair(rows, 'aflnn')),
            ('both axes, afl', bench_pair(rows, 'afl')),
            ('one axis,  aflnn', bench_single(rows, 'aflnn')),
            ('one axis,  afl', bench_single(rows, 'afl')),
            ('NN step only, plain Python (used)', bench_nn_python(rows)),
            ('NN step only, numpy arrays', bench_nn_numpy(rows)),
        ]
        adaptive, fit_costs = bench_adaptive_pair(rows)
        results.insert(2, ('both axes, adaptive (target p99 <= 200 us)', adaptive))
    finally:
        gc.enable()
    gc_on = bench_pair(rows, 'aflnn')
    print(f'{args.steps} steps each (first 500 discarded as warm-up), gc disabled unless noted')
    for name, ns in results:
        print(f'  {name:42s} {percentiles(ns[500:])}')
    print(f'  {"both axes, aflnn, gc enabled":42s} {percentiles(gc_on[500:])}')
    print(
        '  adaptive, apart from the step (20 s circle, 4 s window, horizon 5): '
        + ', '.join(f'{name} {seconds:.2f} s' for name, seconds in fit_costs.items())
    )


if __name__ == '__main__':
    main()
