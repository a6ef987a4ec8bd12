"""Plant cost: one accelerations() call (numba and numpy paths), PlantSim.run real-time factor at
1 kHz RK4 over 10 s simulated, and numba's first-compile time (cold cache) vs a cached start.

    python bench/bench_plant.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

STARTUP = r"""
import json, time
t0 = time.perf_counter()
from ballplate_common import dynamics as plant
from ballplate_sim.integrator import PlantSim
t_import = time.perf_counter() - t0
t0 = time.perf_counter()
plant.accelerations([0.01, 0.0, 0.0, 0.01], [0.0] * 4, [0.0, 0.0], plant.PlantParams.paper())
t_accel = time.perf_counter() - t0
t0 = time.perf_counter()
PlantSim(plant.PlantParams.paper()).run([0.0, 0.0], 1)
t_run = time.perf_counter() - t0
print(json.dumps([plant.NUMBA_ENABLED, t_import, t_accel, t_run]))
"""


def percentiles(samples_s):
    us = np.asarray(samples_s) * 1e6
    return f'median {np.median(us):7.2f} us   p99 {np.percentile(us, 99):7.2f} us'


def time_calls(fn, n):
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def startup(cache_dir, no_numba=False):
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    if no_numba:
        env['BALLPLATE_NO_NUMBA'] = '1'
    out = subprocess.run([sys.executable, '-c', STARTUP], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def main() -> None:
    with tempfile.TemporaryDirectory() as cache_dir:
        cold = startup(cache_dir)
        warm = startup(cache_dir)
    for what, (_, imported, first_accel, first_run) in (
        ('compile (fresh NUMBA_CACHE_DIR),', cold),
        ('cached start,', warm),
    ):
        print(
            f'numba {what:32s} s: import {imported:.2f}, first accelerations {first_accel:.2f}, '
            f'first PlantSim.run {first_run:.2f}'
        )

    from ballplate_common import dynamics as plant
    from ballplate_sim.integrator import PlantSim

    params = plant.PlantParams.paper()
    P = plant.param_vector(params)
    rng = np.random.default_rng(1)
    q = np.array([0.05, -0.03, 0.02, -0.01])
    qd = rng.uniform(-0.5, 0.5, 4)
    tau = np.array([0.01, -0.02])
    plant.accelerations(q, qd, tau, params)

    print(f'\nnumba enabled: {plant.NUMBA_ENABLED}')
    print(
        'accelerations() public call, numba      :',
        percentiles(time_calls(lambda: plant.accelerations(q, qd, tau, params), 20000)),
    )
    kernel = plant.accel_kernel
    print(
        'accel_kernel called from Python, numba  :',
        percentiles(
            time_calls(lambda: kernel(q[0], q[1], q[2], q[3], qd[0], qd[1], qd[2], qd[3], tau[0], tau[1], P), 20000)
        ),
    )
    print(
        'numpy path (python scalars + linalg)    :',
        percentiles(time_calls(lambda: plant.accelerations_numpy(q, qd, tau, P), 5000)),
    )

    for name in ('paper', 'hardware'):
        p = plant.PlantParams.named(name)
        sim = PlantSim(p, dt=1e-3, method='rk4', q0=[0.01, -0.01, 0.0, 0.0])
        sim.run([0.0, 0.0], 1)
        sim.reset(q0=[0.01, -0.01, 0.0, 0.0])
        t0 = time.perf_counter()
        sim.run([0.001, -0.001], 10000)  # 10 s simulated, one run
        wall = time.perf_counter() - t0
        path = 'python loop + Actuation per step' if p.motor_chain else 'njit loop'
        print(
            f'PlantSim.run 10 s at 1 kHz RK4, {name:8s} ({path}): wall {wall * 1e3:7.1f} ms, '
            f'real-time factor {10.0 / wall:7.0f}x, {wall / 40000 * 1e6:.2f} us per accel evaluation'
        )

    with tempfile.TemporaryDirectory() as cache_dir:
        code = (
            'import time; from ballplate_common import dynamics as plant; '
            'from ballplate_sim.integrator import PlantSim; '
            'sim = PlantSim(plant.PlantParams.paper(), q0=[0.01, -0.01, 0, 0]); t0 = time.perf_counter(); '
            'sim.run([0.001, -0.001], 1000); print(time.perf_counter() - t0)'
        )
        env = dict(os.environ, BALLPLATE_NO_NUMBA='1', NUMBA_CACHE_DIR=cache_dir)
        wall = float(
            subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True).stdout
        )
    print(
        f'PlantSim.run 1 s at 1 kHz RK4, BALLPLATE_NO_NUMBA=1 (pure Python): wall {wall * 1e3:.0f} ms, '
        f'real-time factor {1.0 / wall:.1f}x'
    )


if __name__ == '__main__':
    main()
