"""Metrics for a person (ballplate_record.summary) against a hand-made metrics dict: every
expected string below is written out by hand from the SI values (m -> mm, three digits)."""

import json

import pytest

from ballplate_record import analyze
from ballplate_record.summary import headline, lines, sig3

#: a circle run as analyze writes it (values chosen so that each rounding rule shows)
METRICS = {
    'scenario': 'circle',
    'controller': 'aflnn',
    'profile': 'ideal',
    'seed': 0,
    'metrics_from': 'ground_truth/ball/state',
    'kind': 'circle',
    'duration_s': 19.99,
    'n_samples': 2000,
    'steady_state_from_s': 10.0,
    'rms_tracking_m': 0.013591,
    'max_error_m': 0.1234567,
    'radius_m': 0.06,
    'rms_radial_m': 0.0057312,
    'mean_radial_error_m': -0.00012,
    'steady_state_error_m': 2e-05,
    'overshoot_m': None,
    'final_position_m': [0.1003, -0.09996],
    'settling_band_m': 0.005,
    'settling_time_s': 0.0,
    'diverged': False,
    'measured': {
        'rms_tracking_m': 0.0137,
        'rms_radial_m': 0.0058,
        'steady_state_error_m': 0.0137,
        'max_error_m': 0.0151,
        'final_position_m': [0.001, -0.002],
        'duration_s': 19.99,
        'diverged': False,
    },
    'frames': {'camera/image_raw': {'recorded': 1, 'expected': 1, 'gaps': []}},
    'bag': 'out/circle-aflnn/run.mcap',
    'truncated': False,
    'missing_topics': [],
    'dds_lost': {},
    'foreign_nodes': [],
    'figures': ['a.png', 'b.png'],
}


@pytest.mark.parametrize(
    'x, text',
    [
        (13.591, '13.6'),
        (5.7312, '5.73'),
        (0.05, '0.0500'),
        (1.2e-5, '0.0000120'),
        (0.0, '0.00'),
        (9.996, '10.0'),
        (-0.12, '-0.120'),
        (123.4567, '123'),
        (1234.4, '1234'),
        (-99.96, '-100'),
    ],
)
def test_three_significant_digits_without_an_exponent(x, text):
    assert sig3(x) == text


def test_headline_in_mm_with_the_report_names():
    assert headline(METRICS) == (
        'RMS tracking error 13.6 mm, RMS radial error 5.73 mm, steady-state error 0.0200 mm, '
        'max error 123 mm, final position (100, -100) mm, over 20.0 s'
    )
    assert headline({**METRICS, 'diverged': True}).endswith(', over 20.0 s, DIVERGED')
    # a stabilize run has no radial error: the row is left out, not printed empty
    stab = {k: v for k, v in METRICS.items() if k not in ('rms_radial_m', 'mean_radial_error_m')}
    assert 'radial' not in headline(stab)


def test_every_line_of_an_analysed_run():
    assert lines(METRICS) == [
        'scenario            circle',
        'controller          aflnn',
        'profile             ideal',
        'seed                0',
        'metrics from        ground_truth/ball/state',
        'RMS tracking error  13.6 mm',
        'RMS radial error    5.73 mm',
        'mean radial error   -0.120 mm',
        'steady-state error  0.0200 mm',
        'max error           123 mm',
        'overshoot           -',
        'settling time       0.00 s',
        'final position      (100, -100) mm',
        'diverged            no',
        'analysed duration   20.0 s',
        'samples             2000',
        'measured            RMS tracking error 13.7 mm, RMS radial error 5.80 mm, steady-state error '
        '13.7 mm, max error 15.1 mm, final position (1.00, -2.00) mm, over 20.0 s '
        '(ball/state, as the controllers saw it)',
        'kind                circle',
        'steady state from   10.0 s',
        'radius              60.0 mm',
        'settling band       5.00 mm',
        'bag                 out/circle-aflnn/run.mcap',
        'truncated           no',
        'missing topics      -',
        'dds lost            -',
        'foreign nodes       -',
        'figures             a.png, b.png',
    ]


def test_the_analyze_cli_prints_the_summary_and_its_json_keeps_si_values(tmp_path, monkeypatch, capsys):
    # the CLI around a hand-made analysis: no bag needed to check what it prints
    class Run:
        missing: list = []
        truncated = False

    metrics = {k: v for k, v in METRICS.items() if k != 'figures'}
    monkeypatch.setattr(analyze, 'contract_problems', lambda bag: [])
    monkeypatch.setattr(analyze, 'load_run', lambda bag: Run())
    monkeypatch.setattr(analyze, 'analyse', lambda run, scenario, **kw: (json.loads(json.dumps(metrics)), {}))
    monkeypatch.setattr(analyze, 'integrity_lines', lambda result: [])
    bag = tmp_path / 'run.mcap'
    assert analyze.main([str(bag), '--no-figures', '--out', str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert 'RMS tracking error  13.6 mm' in out and 'final position      (100, -100) mm' in out
    assert not any('0.013591' in line or 'rms_tracking_m' in line for line in out)
    assert analyze.main([str(bag), '--no-figures', '--json', '--out', str(tmp_path)]) == 0
    printed = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert printed['rms_tracking_m'] == 0.013591 and printed['final_position_m'] == [0.1003, -0.09996]
    assert json.loads((tmp_path / 'metrics.json').read_text()) == printed
