"""docs/identification.md's worked example, end to end: a plate whose parameters the tool is not
told (docs/identification/unknown_plate.yaml), an excite run and a circle-slow run recorded from
it, the plate identified from the first (the ball's mass and radius given, as a user weighs and
measures them) and validated on the second; then AFL, the design model's inverse dynamics as
feedforward (mode adaptive with learning off) and the adaptive compensator (issue 14) with the
identified plate as their design model against the paper's, on cases neither the fit nor
anything else was tuned on.

    python bench/identify_example.py [--out DIR] [--workers 2]

The bags are the headless runner's (``experiment ... --bag``: the graph's topics and stamps;
``scripts/sim.sh --plant-params`` records the same, docs/identification.md). Prints the
identification's table, the held-out check and one line per case: RMS tracking error (mm) of
each controller with each design model, and the bound (the true plate's inverse dynamics).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
UNKNOWN = REPO / 'docs' / 'identification' / 'unknown_plate.yaml'

#: held-out cases: (scenario, trajectory options), none of them the excite run or its path
CASES = (
    ('circle-slow', ()),
    ('figure8', ()),
    ('square', ()),
    ('wander', (('path_seed', 100),)),
    ('wander', (('path_seed', 101),)),
    ('stabilize', ()),
)


def case_run(args: tuple) -> tuple:
    from ballplate_bringup.experiment import run
    from ballplate_common.params import PlantParams
    from ballplate_common.scenarios import get_scenario
    from ballplate_control.axis_controller import AxisConfig

    scenario, options, controller, design_path = args
    plant = PlantParams.from_yaml(UNKNOWN)
    design = PlantParams.from_yaml(design_path) if design_path else None
    sc = get_scenario(scenario).with_overrides(**dict(options))
    config = None
    if controller == 'inverse':  # adaptive's learning-off twin: the design model's inverse, never refitted
        controller, config = 'adaptive', AxisConfig.from_mapping({'adaptive.learn': False})
    m = run(sc, controller, seed=0, plant=plant, design=design, config=config).metrics
    if m.get('diverged'):
        return args, None
    key = 'rms_radial_m' if m.get('rms_radial_m') is not None and scenario.startswith('circle') else 'rms_tracking_m'
    if scenario == 'stabilize':
        key = 'steady_state_error_m'
    return args, (key, m[key] * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default=str(REPO / 'out' / 'identify-example'))
    ap.add_argument('--workers', type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from ballplate_bringup import identify as cli
    from ballplate_bringup.run_bag import record_run
    from ballplate_common.params import PlantParams

    truth = PlantParams.from_yaml(UNKNOWN)
    excite = record_run(out / 'excite.mcap', truth, 'excite', seed=1)
    circle = record_run(out / 'circle-slow.mcap', truth, 'circle-slow', seed=2)
    identified = out / 'plant.yaml'
    argv = [excite, '--fix', f'm_b={truth.m_b}', '--fix', f'r={truth.r}', '--validate', circle]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main([*argv, '--out', str(identified)])
    print(f'$ scripts/identify.sh {" ".join(argv)} --out {identified}')
    print(buf.getvalue())
    if code != 0:
        return code
    report = json.loads(Path(f'{identified.with_suffix("")}.report.json').read_text())
    print('truth vs identified:')
    for row in report['parameters']:
        true = getattr(truth, row['name'])
        se = f'+- {row["std_error"]:.3g}' if row['identified'] else '(held)'
        print(f'  {row["name"]:24s} truth {true:10.5g}  identified {row["value"]:10.5g} {se}')
    jobs = [
        (scenario, options, controller, design)
        for scenario, options in CASES
        for controller, designs in (
            ('afl', ('', str(identified))),
            ('inverse', ('', str(identified))),
            ('adaptive', ('', str(identified))),
            ('bound', ('',)),
        )
        for design in designs
    ]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = dict(pool.map(case_run, jobs))
    print('\nheld-out cases on the unknown plate, design model paper -> identified (mm):')
    print(f'  {"case":28s} {"metric":22s} {"AFL":>18s} {"model inverse":>18s} {"adaptive":>18s} {"bound":>8s}')
    for scenario, options in CASES:
        label = scenario + ''.join(f' {k}={v}' for k, v in options)
        cells, metric = [], ''
        for controller in ('afl', 'inverse', 'adaptive'):
            pair = [results[(scenario, options, controller, d)] for d in ('', str(identified))]
            metric = next((r[0] for r in pair if r), metric)
            cells.append(' -> '.join('diverged' if r is None else f'{r[1]:.2f}' for r in pair))
        bound = results[(scenario, options, 'bound', '')]
        bound_text = '-' if bound is None else f'{bound[1]:.2f}'
        print(f'  {label:28s} {metric:22s} {cells[0]:>18s} {cells[1]:>18s} {cells[2]:>18s} {bound_text:>8s}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
