"""The headless runner's line for a person: the report's names, mm, three digits, the same
numbers as its --json (ballplate_record.summary has the format's own tests)."""

import json
import re

import pytest

from ballplate_bringup.experiment import main


def test_the_printed_line_is_the_json_in_mm_to_three_digits(tmp_path, capsys):
    assert main(['circle', '--controller', 'afl', '--duration', '1', '--quiet', '--out', str(tmp_path)]) == 0
    line = capsys.readouterr().out.strip()
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert line.startswith('circle / afl / ideal: RMS tracking error '), line
    assert 'rms_' not in line and '_m ' not in line
    for name, key in (
        ('RMS tracking error', 'rms_tracking_m'),
        ('RMS radial error', 'rms_radial_m'),
        ('steady-state error', 'steady_state_error_m'),
        ('max error', 'max_error_m'),
    ):
        text = re.search(rf'{name} (-?[0-9.]+) mm', line).group(1)
        assert len(text.replace('-', '').replace('.', '').lstrip('0')) == 3, text  # 3 significant digits
        assert float(text) == pytest.approx(metrics[key] * 1e3, rel=5e-3)
    x, y = map(float, re.search(r'final position \((-?[0-9.]+), (-?[0-9.]+)\) mm', line).groups())
    assert (x, y) == pytest.approx([v * 1e3 for v in metrics['final_position_m']], rel=5e-3)
    duration = float(re.search(r', over ([0-9.]+) s$', line).group(1))
    assert duration == pytest.approx(metrics['duration_s'], rel=5e-3)
