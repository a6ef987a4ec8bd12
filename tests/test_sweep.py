"""The sweep tool end to end (issue 13, "Must hold"): the same spec gives the same rows, to the bit,
on 1 and 2 local workers and on a scheduler and workers started as separate processes (as a
cluster is); a worker killed mid-study loses nothing; --resume runs only what is missing; a bad
spec runs nothing; the engine listens on loopback only. The reference for the numbers is
``sweep.run_row`` called in this process, one row after another (no Dask)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballplate_bringup import sweep
from ballplate_bringup.sweep_spec import expand, load_spec
from ballplate_common import netguard
from ballplate_common.testing import children, loopback_env

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
#: 3 cases x 2 controllers x 2 plant draws, 2 s each (~0.1 s of CPU a run)
SMALL = """
name: small
scenarios:
  - {name: circle, radius: [0.04, 0.06], omega: 6.0}
  - {name: stabilize}
controllers: [afl, aflnn]
seeds: [0]
duration: 2.0
plant: {draws: 2, seed: 7, factors: {m_b: {normal: [1.0, 0.1]}, I_px: {uniform: [0.8, 1.2]}}}
"""
VOLATILE = ('wall_time_s', 'worker')


def write_spec(tmp_path: Path, text: str, name: str = 'spec.yaml') -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def sweep_cli(*args, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_bringup.sweep', *map(str, args), '--quiet'],
        env=loopback_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check:
        assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


def serial_rows(spec_path: Path) -> list[dict]:
    return stable([sweep.run_row(row) for row in expand(load_spec(str(spec_path)))])


def table(out: Path) -> list[dict]:
    return sweep.read_table(out / 'results.parquet')


def test_rows_are_identical_on_one_and_two_workers_and_on_an_external_scheduler(tmp_path):
    spec = write_spec(tmp_path, SMALL)
    reference = serial_rows(spec)
    assert len(reference) == 12 and all(r['status'] == 'ok' for r in reference)
    for workers in (1, 2):
        sweep_cli(spec, '--workers', workers, '--out', tmp_path / f'w{workers}')
        assert stable(table(tmp_path / f'w{workers}')) == reference, workers
    # a scheduler and a worker process started as on a cluster (dask scheduler / dask worker)
    env = loopback_env()
    scheduler_file = tmp_path / 'scheduler.json'
    cluster = [
        subprocess.Popen(
            [
                str(VENV_BIN / 'dask'),
                'scheduler',
                '--host',
                '127.0.0.1',
                '--port',
                '0',
                '--no-dashboard',
                '--scheduler-file',
                str(scheduler_file),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    ]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())['address']
        assert address.startswith('tcp://127.0.0.1:'), address
        cluster.append(
            subprocess.Popen(
                [
                    str(VENV_BIN / 'dask'),
                    'worker',
                    address,
                    '--nworkers',
                    '2',
                    '--nthreads',
                    '1',
                    '--host',
                    '127.0.0.1',
                    '--no-dashboard',
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        )
        done = sweep_cli(spec, '--scheduler', address, '--out', tmp_path / 'external')
        assert stable(table(tmp_path / 'external')) == reference
        workers = {r['worker'] for r in table(tmp_path / 'external')}
        assert all(int(w.split(':')[1]) not in (os.getpid(),) for w in workers), workers
        assert 'sweep: 12 runs (0 reused): 12 ok, 0 diverged, 0 errors' in done.stdout
    finally:
        for proc in reversed(cluster):
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in cluster:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
    # the CSV holds the same numbers (repr of floats: exact)
    import csv

    with open(tmp_path / 'w2' / 'results.csv') as stream:
        first = next(csv.DictReader(stream))
    assert float(first['rms_tracking_m']) == reference[0]['rms_tracking_m']


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        for child in children(todo.pop()):
            out.append(child)
            todo.append(child)
    return out


def test_a_killed_worker_loses_no_result_and_the_engine_stays_on_loopback(tmp_path):
    text = SMALL.replace('seeds: [0]', 'seeds: [0, 1, 2]').replace('duration: 2.0', 'duration: 3.0')
    spec = write_spec(tmp_path, text)
    out = tmp_path / 'killed'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_bringup.sweep', str(spec), '--workers', '2', '--out', str(out), '--quiet'],
        env=loopback_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    exposed: list = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and killed is None:
            rows_file = out / 'rows.jsonl'
            if rows_file.exists() and len(rows_file.read_text().splitlines()) >= 3:
                # every process of the engine (the client with its scheduler, nannies, workers)
                for pid in [proc.pid] + descendants(proc.pid):
                    exposed += [(pid, s) for s in netguard.exposed_sockets(pid)]
                workers = [
                    p
                    for p in descendants(proc.pid)
                    if b'spawn_main' in Path(f'/proc/{p}/cmdline').read_bytes()
                    or b'forkserver' in Path(f'/proc/{p}/cmdline').read_bytes()
                ]
                leaves = [p for p in workers if not children(p)]
                assert leaves, workers
                killed = leaves[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, 'the study ended before a worker could be killed'
    assert proc.returncode == 0, stdout + stderr
    assert exposed == [], exposed
    rows = table(out)
    assert len(rows) == 36 and all(r['status'] == 'ok' for r in rows)
    assert stable(rows) == serial_rows(spec)


def test_resume_runs_only_what_is_missing_and_a_second_study_in_the_same_place_is_refused(tmp_path):
    spec = write_spec(tmp_path, SMALL)
    out = tmp_path / 'study'
    sweep_cli(spec, '--workers', '2', '--out', out)
    complete = stable(table(out))
    lines = (out / 'rows.jsonl').read_text().splitlines()
    # as if stopped after 5 results, in the middle of writing the 6th
    (out / 'rows.jsonl').write_text('\n'.join(lines[:5]) + '\n' + lines[5][: len(lines[5]) // 2])
    refused = sweep_cli(spec, '--workers', '2', '--out', out, check=False)
    assert refused.returncode == 2 and 'holds results of a study (5 runs): --resume' in refused.stderr, refused.stderr
    resumed = sweep_cli(spec, '--workers', '2', '--out', out, '--resume')
    assert 'sweep: 12 runs (5 reused)' in resumed.stdout, resumed.stdout
    assert stable(table(out)) == complete


def test_an_interrupted_study_keeps_its_results_and_resumes_to_the_same_rows(tmp_path):
    spec = write_spec(
        tmp_path, SMALL.replace('seeds: [0]', 'seeds: [0, 1, 2]').replace('duration: 2.0', 'duration: 3.0')
    )
    out = tmp_path / 'interrupted'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_bringup.sweep', str(spec), '--workers', '2', '--out', str(out), '--quiet'],
        env=loopback_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        rows_file = out / 'rows.jsonl'
        while time.monotonic() < deadline:
            if rows_file.exists() and len(rows_file.read_text().splitlines()) >= 3:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = len((out / 'rows.jsonl').read_text().splitlines())
    assert proc.returncode == 130 and f'interrupted; {kept} of 36 runs kept' in stderr, stderr
    assert 3 <= kept < 36 and not (out / 'results.parquet').exists()
    resumed = sweep_cli(spec, '--workers', '2', '--out', out, '--resume')
    assert f'sweep: 36 runs ({kept} reused)' in resumed.stdout, resumed.stdout
    assert stable(table(out)) == serial_rows(spec)


def test_a_bad_spec_runs_nothing_and_a_diverged_or_failing_run_is_a_row(tmp_path):
    bad = write_spec(tmp_path, SMALL.replace('controllers: [afl, aflnn]', 'controllers: [afl, pidd]'))
    proc = sweep_cli(bad, '--out', tmp_path / 'bad', check=False)
    assert proc.returncode == 2 and "controllers: unknown 'pidd'" in proc.stderr, proc.stderr
    assert not (tmp_path / 'bad').exists()
    # a 0.1 s control period: AFL loses the ball (measured: diverged within 4 s of a circle)
    diverging = write_spec(
        tmp_path,
        'scenarios: [{name: circle}]\ncontrollers: [afl]\ncontrol_period: [0.01, 0.1]\nduration: 4.0\n',
        'diverging.yaml',
    )
    done = sweep_cli(diverging, '--workers', '1', '--out', tmp_path / 'div')
    rows = table(tmp_path / 'div')
    assert [r['status'] for r in rows] == ['ok', 'diverged'], rows
    assert rows[1]['error'].startswith('the ball left the plate at t = ') and rows[1]['rms_tracking_m'] is None
    assert '1 ok, 1 diverged, 0 errors' in done.stdout
    summary = (tmp_path / 'div' / 'summary.md').read_text()
    assert '| diverged |' in summary and 'control_period_s=0.1' in summary
    broken = sweep.run_row({**expand(load_spec(str(diverging)))[0], 'scenario': 'no-such'})
    assert broken['status'] == 'error' and "unknown scenario 'no-such'" in broken['error']
