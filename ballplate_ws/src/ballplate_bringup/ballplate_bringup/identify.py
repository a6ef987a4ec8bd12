"""Identify a plate's parameters from recorded runs: ``scripts/identify.sh`` (docs/identification.md).

    python -m ballplate_bringup.identify BAG [BAG ...] [--params NAME,...] [--fix NAME=VALUE ...]
        [--start paper|hardware|FILE] [--validate BAG ...] [--out plant.yaml] [--json]

BAG: runs of the plate (an ``excite`` run is made for it: ``scripts/hw.sh --scenario excite
--controller afl``). The fit (ballplate_bringup.identification) starts from ``--start`` (a named
set or a plant YAML; default hardware: the sensor fields, limits and the motor chain switch,
which are not identified, come from it) and fits ``--params`` (default: every identifiable
parameter) with ``--fix`` values held. It prints each parameter with its standard error, the
correlations, and what these runs cannot determine, and why.

``--out`` (written only when the fit converged): the plant YAML in the simulator's format
(``scripts/sim.sh --plant-params``, the runner's ``--plant-params`` / ``--design-params``), each
line with its standard error or the reason it was held, and ``<out stem>.report.json`` beside it.

``--validate BAG``: runs the fit did not see. For each, (1) the ball predicted open loop from
the recorded states and commands over ``--window`` s, the identified model against the start
model, and (2) the recorded run simulated again in closed loop on the identified plant (the
scenario, controller and seed from the bag's metadata, the controller's defaults), its ball
against the recorded one; RMS of both, and a figure ``<out stem>.validation.png``.

Exit 0: identified (and validated); 1: the fit failed or diverged (nothing written); 2: bad
input (a bag that is missing, unreadable, lacks the topics or is too short; a bad option).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_bringup.identification import (
    DEFAULT_FREE,
    PARAMETERS,
    Data,
    IdentifyError,
    Result,
    extract,
    identify,
    predict_positions,
)
from ballplate_common.params import NAMED_SETS, PlantParams
from ballplate_common.scenarios import SCENARIOS, TRAJECTORY_OPTIONS
from ballplate_record.bag import load_run
from ballplate_record.mcap_records import BagError


def parse_fix(items: Sequence[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or ():
        if '=' not in item:
            raise IdentifyError(f'--fix expects NAME=VALUE, got {item!r}')
        name, text = item.split('=', 1)
        if name not in PARAMETERS:
            raise IdentifyError(f'--fix: unknown parameter {name!r}; identifiable: {", ".join(PARAMETERS)}')
        try:
            value = float(text)
        except ValueError:
            raise IdentifyError(f'--fix {name}: {text!r} is not a number') from None
        if not math.isfinite(value):
            raise IdentifyError(f'--fix {name}: {text!r} is not finite')
        out[name] = value
    return out


def parse_params(text: str | None) -> tuple[str, ...]:
    if not text:
        return DEFAULT_FREE
    names = tuple(n.strip() for n in text.split(',') if n.strip())
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown:
        raise IdentifyError(f'--params: unknown {", ".join(unknown)}; identifiable: {", ".join(PARAMETERS)}')
    return names


def start_model(text: str) -> PlantParams:
    if text in NAMED_SETS:
        return PlantParams.named(text)
    path = Path(text)
    if not path.is_file():
        raise IdentifyError(f'--start {text!r}: neither a named set ({", ".join(NAMED_SETS)}) nor a file')
    try:
        return PlantParams.from_yaml(path)
    except (ValueError, TypeError, OSError) as exc:
        raise IdentifyError(f'--start {text}: {exc}') from None


def load(path: str) -> Data:
    """A bag's usable holds; IdentifyError with the reason otherwise."""
    try:
        run = load_run(path)
    except BagError as exc:
        raise IdentifyError(str(exc)) from None
    except Exception as exc:  # a file that is not MCAP at all: mcap's own errors
        raise IdentifyError(f'{path}: not a readable bag ({type(exc).__name__}: {exc})') from None
    if run.truncated:
        print(f'identify: note: {path} is truncated; its complete records are used', file=sys.stderr)
    return extract(run)


# ----------------------------------------------------------------------------- output
def _fmt(value: float) -> str:
    """Six significant digits that YAML reads back as a float (a mantissa with a point)."""
    text = f'{float(value):.6g}'
    mantissa, _, exponent = text.partition('e')
    if '.' not in mantissa:
        mantissa += '.0'
    return mantissa + ('e' + exponent if exponent else '')


def plant_yaml(result: Result, sources: Sequence[str], command: str) -> str:
    """The identified plant as a ROS 2 parameters file (the format of plant_hardware.yaml)."""
    lines = [
        '# Plant parameters identified by scripts/identify.sh (docs/identification.md)',
        f'# from: {", ".join(sources)}',
        f'# command: {command}',
        f'# written {time.strftime("%Y-%m-%d %H:%M:%S")}; fit RMS {result.rms:.4f} (start {result.rms_start:.4f}) '
        f'over {result.holds} holds',
        '# Each identified value carries its standard error; the others say why they were not identified.',
        '/**:',
        '  ros__parameters:',
        '    plant:',
    ]
    for field in dataclasses.fields(PlantParams):
        value = getattr(result.params, field.name)
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif math.isinf(value):
            text = '.inf'
        else:
            text = _fmt(value)
        if field.name in result.free:
            note = f'identified, +- {result.std_errors[field.name]:.3g}'
        elif field.name in result.fixed:
            note = 'held: ' + result.fixed[field.name].split(';')[0]
        else:
            note = 'from the start model (not identified here)'
        lines.append(f'      {field.name}: {text}  # {note}')
    return '\n'.join(lines) + '\n'


def report_dict(result: Result, data: Sequence[Data], validation: list[dict[str, Any]], wall_s: float) -> dict:
    return {
        'parameters': result.table(),
        'identified': list(result.free),
        'not_identified': result.fixed,
        'correlation': {'names': list(result.free), 'matrix': np.round(result.correlation, 4).tolist()},
        'fit': {
            'rms': result.rms,
            'rms_start': result.rms_start,
            'holds': result.holds,
            'evaluations': result.evaluations,
            'autocorrelation_time': result.autocorrelation_time,
            'message': result.message,
            'wall_time_s': round(wall_s, 2),
        },
        'bags': [
            {'path': d.source, 'holds': d.holds, 'segments': len(d.segments), 'excluded': d.excluded} for d in data
        ],
        'validation': validation,
    }


def print_result(result: Result, out=sys.stdout) -> None:
    print(
        f'fit RMS {result.rms:.4f} (start model {result.rms_start:.4f}), {result.holds} holds, '
        f'{result.evaluations} model evaluations',
        file=out,
    )
    print(f'{"parameter":24s} {"value":>12s} {"std error":>10s} {"start":>12s}', file=out)
    for row in result.table():
        se = f'{row["std_error"]:.3g}' if row['identified'] else '-'
        print(f'{row["name"]:24s} {row["value"]:12.6g} {se:>10s} {row["start"]:12.6g}', file=out)
    if result.free:
        print('correlations above 0.5:', file=out)
        c = result.correlation
        pairs = [
            (abs(c[i, j]), result.free[i], result.free[j], c[i, j])
            for i in range(len(result.free))
            for j in range(i + 1, len(result.free))
            if abs(c[i, j]) > 0.5
        ]
        for _, a, b, v in sorted(pairs, reverse=True):
            print(f'  {a} / {b}: {v:+.2f}', file=out)
        if not pairs:
            print('  none', file=out)
    not_fitted = {k: v for k, v in result.fixed.items() if not v.startswith('not asked')}
    if not_fitted:
        print('not identified from these runs:', file=out)
        for name, why in not_fitted.items():
            print(f'  {name}: {why}', file=out)


# ----------------------------------------------------------------------------- validation
def _scenario_of(meta: dict[str, str], duration: float):
    """(scenario with the bag's trajectory options, controller, seed), or None without metadata."""
    from ballplate_control.axis_controller import MODES

    name, controller = meta.get('scenario'), meta.get('controller', 'afl')
    if name not in SCENARIOS or controller not in MODES:
        return None
    overrides: dict[str, Any] = {}
    try:  # metadata a bag carries but this version cannot read: no closed-loop check, said so
        for key in TRAJECTORY_OPTIONS:
            if key in meta:
                values = [float(v) for v in meta[key].split()]
                overrides[key] = tuple(values) if key == 'target' else values[0]
        scenario = SCENARIOS[name].with_overrides(duration_s=round(duration, 2), **overrides)
        return scenario, controller, int(meta.get('seed', '0'))
    except (ValueError, IndexError):
        return None


def closed_loop(params: PlantParams, data: Data) -> dict[str, Any] | None:
    """The recorded run simulated again on `params` (its sensor model, the bag's seed: on a
    simulated bag the same noise draws), or None when the bag does not say what ran."""
    from ballplate_bringup.experiment import run

    found = _scenario_of(data.metadata, data.duration)
    if found is None:
        return None
    scenario, controller, seed = found
    result = run(scenario, controller, seed=seed, plant=params)
    return {
        't': result.series['t'],
        'position': result.series['position'],
        'scenario': scenario.name,
        'controller': controller,
    }


def validate(result: Result, data: Data, window: float) -> dict[str, Any]:
    """Open-loop prediction and closed-loop re-simulation of a held-out bag (module doc)."""
    horizon = max(1, int(round(window / data.period)))
    out: dict[str, Any] = {'bag': data.source, 'window_s': horizon * data.period}
    curves: dict[str, Any] = {}
    for label, params in (('identified', result.params), ('start', result.start)):
        errors = []
        for seg in data.segments:
            if seg.holds < horizon + 1:
                continue
            predicted, measured, t = predict_positions(params, seg, data.period, horizon, stride=horizon)
            errors.append(np.linalg.norm(predicted - measured, axis=-1))
            if label == 'identified' and 'prediction' not in curves:
                curves['prediction'] = (t, predicted, measured)
        if errors:
            e = np.concatenate(errors)
            out[f'prediction_rms_mm_{label}'] = float(np.sqrt(np.mean(e**2)) * 1e3)
    # the simulated ball against the recorded truth where the bag has it (a simulated run), else
    # against the measured ball (whose noise is then part of the figure)
    if data.truth is not None:
        recorded_t, recorded = data.truth
        out['closed_loop_against'] = 'ground_truth/ball/state'
    else:
        recorded_t = np.concatenate([s.t for s in data.segments])
        recorded = np.concatenate([s.states[:, :2] for s in data.segments])
        out['closed_loop_against'] = 'ball/state'
    for label, params in (('identified', result.params), ('start', result.start)):
        sim = closed_loop(params, data)
        if sim is None:
            out['closed_loop'] = (
                'the bag names no scenario and controller it can rerun (metadata): closed-loop check skipped'
            )
            break
        simulated = np.column_stack([np.interp(recorded_t, sim['t'], sim['position'][:, i]) for i in range(2)])
        inside = recorded_t <= sim['t'][-1]
        err = np.linalg.norm(simulated[inside] - recorded[inside], axis=1)
        out[f'closed_loop_rms_mm_{label}'] = float(np.sqrt(np.mean(err**2)) * 1e3)
        out['closed_loop_run'] = f'{sim["scenario"]} / {sim["controller"]}'
        curves[f'closed_{label}'] = (recorded_t, simulated)
    curves['recorded'] = (recorded_t, recorded)
    out['_curves'] = curves
    return out


def plot_validation(entry: dict[str, Any], path: Path) -> str:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from ballplate_record.figures import save_figure

    curves = entry['_curves']
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t, recorded = curves['recorded']
    for i, name in enumerate('xy'):
        ax = axes[i]
        ax.plot(t, recorded[:, i] * 1e3, 'k.', ms=1.5, label='recorded')
        for label, style in (('identified', 'C0-'), ('start', 'C3--')):
            if f'closed_{label}' in curves:
                ts, sim = curves[f'closed_{label}']
                rms = entry.get(f'closed_loop_rms_mm_{label}')
                ax.plot(ts, sim[:, i] * 1e3, style, lw=1, label=f'closed loop, {label} model (RMS {rms:.2f} mm)')
        ax.set_ylabel(f'{name} (mm)')
        ax.legend(loc='upper right', fontsize=7)
    if 'prediction' in curves:
        tp, predicted, measured = curves['prediction']
        err = np.linalg.norm(predicted - measured, axis=-1) * 1e3
        axes[2].plot(
            tp, err, 'C0.', ms=2, label=f'identified (RMS {entry.get("prediction_rms_mm_identified", 0):.2f} mm)'
        )
        axes[2].set_ylabel(f'open-loop error after {entry["window_s"]:.2f} s (mm)')
        axes[2].legend(loc='upper right', fontsize=7)
    axes[2].set_xlabel('t (s)')
    return save_figure(fig, path, f'held-out run: {Path(entry["bag"]).name}')


# ----------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='identify', description=__doc__.split('\n\n')[0])
    p.add_argument('bags', nargs='+', metavar='BAG')
    p.add_argument(
        '--params', help=f'parameters to identify, comma-separated (default: all of {", ".join(PARAMETERS)})'
    )
    p.add_argument('--fix', action='append', metavar='NAME=VALUE', help='hold a parameter at a measured value')
    p.add_argument('--start', default='hardware', help=f'start model: {", ".join(NAMED_SETS)} or a plant YAML')
    p.add_argument('--validate', nargs='+', default=[], metavar='BAG', help='held-out runs to validate on')
    p.add_argument('--window', type=float, default=0.5, help='open-loop prediction window of the validation, s')
    p.add_argument('--horizon', type=int, default=5, help='holds of each equation-error prediction')
    p.add_argument('--out', help='plant YAML to write (and <stem>.report.json, <stem>.validation.png)')
    p.add_argument('--json', action='store_true', help='print the report as JSON (last line)')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    started = time.monotonic()
    try:
        if not (1 <= args.horizon <= 50):
            raise IdentifyError(f'--horizon must be 1..50 holds, got {args.horizon}')
        if not (math.isfinite(args.window) and 0.0 < args.window <= 10.0):
            raise IdentifyError(f'--window must be in (0, 10] s, got {args.window}')
        free = parse_params(args.params)
        fixed = parse_fix(args.fix)
        start = start_model(args.start)
        try:
            start.replace(**fixed)  # a held value PlantParams refuses is bad input
        except (ValueError, TypeError) as exc:
            raise IdentifyError(f'--fix: {exc}') from None
        data = [load(b) for b in args.bags]
        held_out = [load(b) for b in args.validate]
    except IdentifyError as exc:
        print(f'identify: error: {exc}', file=sys.stderr)
        return 2
    for d in [*data, *held_out]:
        print(
            f'{d.source}: {d.holds} usable holds in {len(d.segments)} segment(s) of {d.duration:.1f} s', file=sys.stderr
        )
        for line in d.excluded:
            print(f'  excluded: {line}', file=sys.stderr)
    try:
        result = identify(data, start, free=free, fixed=fixed, horizon=args.horizon)
    except IdentifyError as exc:
        print(f'identify: error: {exc}', file=sys.stderr)
        return 1
    print_result(result, sys.stdout if not args.json else sys.stderr)
    validation = []
    for d in held_out:
        entry = validate(result, d, args.window)
        validation.append(entry)
        parts = [f'held-out {Path(d.source).name}:']
        for key, label in (
            ('prediction_rms_mm_identified', 'open loop identified'),
            ('prediction_rms_mm_start', 'start'),
            ('closed_loop_rms_mm_identified', 'closed loop identified'),
            ('closed_loop_rms_mm_start', 'start'),
        ):
            if key in entry:
                parts.append(f'{label} {entry[key]:.3f} mm')
        if isinstance(entry.get('closed_loop'), str):
            parts.append(entry['closed_loop'])
        print(' '.join(parts), file=sys.stderr if args.json else sys.stdout)
    wall = time.monotonic() - started
    report = report_dict(result, data, [{k: v for k, v in e.items() if k != '_curves'} for e in validation], wall)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        command = 'identify ' + ' '.join(argv if argv is not None else sys.argv[1:])
        out.write_text(plant_yaml(result, [d.source for d in data], command))
        PlantParams.from_yaml(out)  # what was written reads back
        stem = out.with_suffix('')
        Path(f'{stem}.report.json').write_text(json.dumps(report, indent=2) + '\n')
        print(f'wrote {out}, {stem}.report.json', file=sys.stderr)
        for i, entry in enumerate(validation):
            suffix = '' if i == 0 else f'.{i}'
            print(f'wrote {plot_validation(entry, Path(f"{stem}.validation{suffix}.png"))}', file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == '__main__':
    sys.exit(main())
