"""Compile the numba kernels into their cache (``cache=True``, beside the sources) before the
test workers start (scripts/test.sh): two workers compiling one kernel at once would both write
its cache file. The calls are the ones the simulator and the model-based controllers make; a
kernel first called otherwise (another argument type) still compiles in the test that calls it.

    python tools/warm_kernels.py
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ballplate_common import dynamics
from ballplate_common.params import PlantParams
from ballplate_sim.integrator import PlantSim


def main() -> int:
    started = time.monotonic()
    if not dynamics.NUMBA_ENABLED:
        print('warm_kernels: numba off: nothing to compile')
        return 0
    for profile in ('paper', 'hardware'):
        params = PlantParams.named(profile)
        PlantSim(params, dt=0.001).run((0.0, 0.0), 1)
        dynamics.model_accelerations(params)(np.zeros((2, 4)), np.zeros((2, 4)), np.zeros((2, 2)))
        dynamics.accelerations(np.zeros(4), np.zeros(4), np.zeros(2), params)
    print(f'warm_kernels: compiled (or loaded) in {time.monotonic() - started:.1f} s', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
