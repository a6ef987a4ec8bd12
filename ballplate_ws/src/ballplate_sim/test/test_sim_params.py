"""What the simulator checks of its parameters beyond their ranges, and its end-of-run figures."""

import pytest

from ballplate_sim.sim_params import check_camera_rate, parse_intervals, steps_per_period
from ballplate_sim.sim_report import latency_report, timing_summary


def test_hidden_ball_intervals():
    assert parse_intervals('', 'camera.hide_ball') == []
    assert parse_intervals(' 1:2.5, 3:4 ,', 'camera.hide_ball') == [(1.0, 2.5), (3.0, 4.0)]
    for bad, message in (
        ('1-2', "'1-2' is not start:end"),
        ('2:1', "'2:1' needs 0 <= start < end"),
        ('-1:1', 'needs 0 <= start'),
        ('1:inf', 'needs 0 <= start'),
    ):
        with pytest.raises(ValueError, match=message):
            parse_intervals(bad, 'camera.hide_ball')


def test_the_control_period_is_a_whole_number_of_plant_steps():
    assert steps_per_period(0.01, 1e-3) == 10
    assert steps_per_period(0.005, 2.5e-4) == 20
    with pytest.raises(ValueError, match='control_period 0.0105 is not a multiple of dt 0.001'):
        steps_per_period(0.0105, 1e-3)


def test_the_frame_rate_stays_within_the_plant_step_rate():
    check_camera_rate(1000.0, 1e-3)  # one frame per step: still each on its own
    with pytest.raises(ValueError, match='camera.rate 1001.0 Hz exceeds the plant step rate 1/dt = 1000 Hz'):
        check_camera_rate(1001.0, 1e-3)


def test_timing_summary_in_ms():
    assert timing_summary([], [], [], []) == ''
    # percentiles of 1, 2, 3 ms: p50 2, p99 = 1 + 0.99 * 2 (numpy's linear interpolation) = 2.98
    text = timing_summary([0.001, 0.002, 0.003], [0.0001, 0.0002, 0.0003], [], [])
    assert text == '; graph answer p50 2.00 ms, p99 2.98 ms; integration p50 0.200 ms'
    assert timing_summary([], [], [0.004], [0.005]) == (
        '; frame render+publish p50 4.000 ms, p99 4.000 ms; frame-to-estimate p50 5.00 ms, p99 5.00 ms'
    )


def test_latency_report_in_ms():
    report = latency_report([1_000_000, 2_000_000, 3_000_000, 4_000_000, 10_000_000])
    # sorted 1, 2, 3, 4, 10 ms: p50 the middle one; p90 at rank 3.6 = 4 + 0.6 * 6 = 7.6
    assert report == {
        'samples': 5,
        'p50_ms': 3.0,
        'p90_ms': pytest.approx(7.6),
        'p99_ms': pytest.approx(9.76),
        'max_ms': 10.0,
    }
    # with the stamps, the series as well (integers, in order)
    series = latency_report([3_000_000, 1_000_000], [20, 10])
    assert (series['p50_ms'], series['stamps_ns'], series['latencies_ns']) == (2.0, [20, 10], [3_000_000, 1_000_000])
    with pytest.raises(ValueError, match='1 stamps for 2 latencies'):
        latency_report([1, 2], [5])
