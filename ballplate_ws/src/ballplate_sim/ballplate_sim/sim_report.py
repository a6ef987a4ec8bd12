"""The simulator's end-of-run figures, without ROS: the timing line of its exit summary and the
real-time latency report (``latency_report`` parameter)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def timing_summary(
    answer_s: Sequence[float], integrate_s: Sequence[float], render_s: Sequence[float], estimate_wait_s: Sequence[float]
) -> str:
    """'; graph answer p50 ... ms' etc. for the figures there are (wall seconds in, ms out); '' for none.

    answer_s: lockstep, a step's samples to both commands; integrate_s: one period's integration
    (frames included); render_s: one frame rendered and published; estimate_wait_s: lockstep, a
    period's last frame to its vision estimate.
    """
    timing = ''
    if len(answer_s):
        answer, integrate = np.array(answer_s) * 1e3, np.array(integrate_s) * 1e3
        timing = (
            f'; graph answer p50 {np.percentile(answer, 50):.2f} ms, p99 '
            f'{np.percentile(answer, 99):.2f} ms; integration p50 {np.percentile(integrate, 50):.3f} ms'
        )
    if len(render_s):
        render = np.array(render_s) * 1e3
        timing += (
            f'; frame render+publish p50 {np.percentile(render, 50):.3f} ms, p99 {np.percentile(render, 99):.3f} ms'
        )
    if len(estimate_wait_s):
        wait = np.array(estimate_wait_s) * 1e3
        timing += f'; frame-to-estimate p50 {np.percentile(wait, 50):.2f} ms, p99 {np.percentile(wait, 99):.2f} ms'
    return timing


def latency_report(latencies_ns: Sequence[int], stamps_ns: Sequence[int] | None = None) -> dict:
    """Percentiles (ms) of the real-time latencies from a sample's stamp to its command's arrival;
    with `stamps_ns` (each command's sample stamp) also the series itself, ``stamps_ns`` and
    ``latencies_ns`` (a benchmark compares stretches of one run: bench/bench_viewer.py)."""
    lat = np.array(latencies_ns) * 1e-6
    report: dict[str, object] = {
        'samples': int(lat.size),
        'p50_ms': float(np.percentile(lat, 50)),
        'p90_ms': float(np.percentile(lat, 90)),
        'p99_ms': float(np.percentile(lat, 99)),
        'max_ms': float(lat.max()),
    }
    if stamps_ns is not None:
        if len(stamps_ns) != len(latencies_ns):
            raise ValueError(f'{len(stamps_ns)} stamps for {len(latencies_ns)} latencies')
        report['stamps_ns'] = [int(s) for s in stamps_ns]
        report['latencies_ns'] = [int(v) for v in latencies_ns]
    return report
