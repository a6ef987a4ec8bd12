"""The simulator's schedulers against hand-worked sequences: a fake clock, a fake node (SimIO).

Numbers: control period 10 ms = 10 plant steps of 1 ms; duration, timeouts and wall times chosen
so every expected call below is worked out by hand in the comments.
"""

import pytest

from ballplate_common.stale_policy import StaleCommandPolicy
from ballplate_sim.scheduler import START, TIMEOUT, WAIT, LockstepScheduler, RealtimeScheduler, StartGate, frame_steps

X, Y = 'plate_x', 'plate_y'
MS = 1_000_000


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeIO:
    """Records what a scheduler asks, in order; plant_ok answers from ``ok``."""

    def __init__(self) -> None:
        self.calls = []
        self.ok = True
        self.now_ns = 0
        self.joints = ((0.0, 0.0), (0.0, 0.0))

    def take(self):
        calls, self.calls = self.calls, []
        return calls

    def publish_samples(self, stamp_ns, fresh):
        self.calls.append(('samples', stamp_ns, fresh))

    def run_plant(self, tau, n_steps):
        self.calls.append(('run', tuple(tau), n_steps))

    def joint_state(self):
        return self.joints

    def publish_frame(self, stamp_ns):
        self.calls.append(('frame', stamp_ns))

    def resend_frame(self):
        self.calls.append(('resend_frame',))

    def plant_ok(self):
        return self.ok

    def ros_now_ns(self):
        return self.now_ns

    def end_run(self):
        self.calls.append(('finish',))

    def fail_run(self, text):
        self.calls.append(('fail', text))

    def log(self, level, text):
        self.calls.append((level, text))

    def set_error_status(self, text):
        self.calls.append(('status', text))


def lockstep(duration_s=0.0, on_missing='abort', frame_rate_hz=None, wait_estimates=False):
    io, clock = FakeIO(), FakeClock()
    counts = {'steps': 0, 'resends': 0, 'frame_resends': 0, 'estimates_missed': 0}
    sched = LockstepScheduler(
        io,
        clock,
        counts,
        joints=(X, Y),
        period_ns=10 * MS,
        n_sub=10,
        dt=1e-3,
        duration_s=duration_s,
        command_timeout_s=3.0,
        resend_period_s=0.2,
        on_missing=on_missing,
        frame_rate_hz=frame_rate_hz,
        wait_estimates=wait_estimates,
        estimate_timeout_s=0.5,
    )
    return sched, io, clock, counts


# ---------------------------------------------------------------------- start gate
def test_start_gate_needs_the_graph_ready_for_the_settle_time_without_a_break():
    gate = StartGate(settle_s=0.5, timeout_s=60.0, since=0.0)
    assert gate.poll(False, 0.1) == WAIT
    assert gate.poll(True, 0.2) == WAIT  # ready since 0.2
    assert gate.poll(True, 0.6) == WAIT  # 0.4 s
    assert gate.poll(False, 0.65) == WAIT  # a reader left: settling starts again
    assert gate.poll(True, 0.7) == WAIT  # ready since 0.7
    assert gate.poll(True, 1.1) == WAIT  # 0.4 s
    assert gate.poll(True, 1.2) == START  # 0.5 s


def test_start_gate_gives_up_after_the_timeout_unless_settled():
    gate = StartGate(settle_s=0.5, timeout_s=60.0, since=10.0)
    assert gate.poll(False, 70.0) == WAIT  # 60 s exactly: not yet beyond
    assert gate.poll(True, 70.01) == TIMEOUT  # ready, but not for 0.5 s, and 60.01 s gone
    late = StartGate(settle_s=0.5, timeout_s=60.0, since=10.0)
    assert late.poll(True, 69.6) == WAIT
    assert late.poll(True, 70.2) == START  # settled wins over the timeout


# ---------------------------------------------------------------------- lockstep
def test_lockstep_sends_a_sample_integrates_once_both_commands_are_in_and_ends_at_duration():
    sched, io, clock, counts = lockstep(duration_s=0.02)
    sched.on_commands({X: 9.0, Y: 9.0})  # before the start: ignored, not stored
    sched.start(wall=5.0)
    assert io.take() == [('samples', 0, True)]
    sched.on_commands({X: 0.5})
    assert io.take() == []  # one joint is not a step
    sched.on_commands({})  # a message with nothing accepted
    assert io.take() == []
    sched.on_commands({Y: -0.25})
    # 10 plant steps under (tau_x, tau_y), then the sample of t = 10 ms
    assert io.take() == [('run', (0.5, -0.25), 10), ('samples', 10 * MS, True)]
    sched.on_commands({Y: 0.125, X: 0.0625})  # the order of arrival does not matter
    # k = 2: t = 20 ms = duration: the last sample goes out (nobody answers it) and the run ends
    assert io.take() == [('run', (0.0625, 0.125), 10), ('samples', 20 * MS, True), ('finish',)]
    assert counts['steps'] == 2 and sched.k == 2 and sched.wall_start == 5.0


def test_lockstep_records_the_answer_and_integration_wall_times():
    sched, io, clock, counts = lockstep()
    clock.t = 1.0
    sched.start(wall=1.0)  # samples out at 1.0
    clock.t = 1.004  # both commands in 4 ms later
    original = io.run_plant

    def slow_run(tau, n):  # integrating takes 2 ms of the fake clock
        original(tau, n)
        clock.t += 0.002

    io.run_plant = slow_run
    sched.on_commands({X: 0.0, Y: 0.0})
    assert sched.answer_s == [pytest.approx(0.004)] and sched.integrate_s == [pytest.approx(0.002)]
    assert sched.step_started_wall == pytest.approx(1.006)  # the next sample left after integrating


def test_lockstep_resends_an_unanswered_sample_every_resend_period_and_aborts_at_the_timeout():
    sched, io, clock, counts = lockstep()
    clock.t = 0.0
    sched.start(wall=0.0)
    io.take()
    sched.tick(0.1)  # 0.1 s: nothing
    sched.tick(0.21)  # 0.21 s > 0.2 s: re-sent, not re-measured
    sched.tick(0.4)  # 0.19 s after the re-send: nothing
    sched.tick(0.42)  # 0.21 s: re-sent
    assert io.take() == [('samples', 0, False), ('samples', 0, False)] and counts['resends'] == 2
    sched.on_commands({X: 0.5})
    sched.tick(3.0)  # 3.0 s is not beyond command_timeout 3 s: a re-send
    assert io.take() == [('samples', 0, False)]
    sched.tick(3.01)
    assert io.take() == [('fail', 'no command for plate_y at t=0.000s after 3.0 s (a controller stopped?)')]


def test_lockstep_on_missing_zero_steps_on_with_zero_torque_for_the_missing_joint_and_reports_once():
    sched, io, clock, counts = lockstep(on_missing='zero')
    sched.start(wall=0.0)
    io.take()
    sched.on_commands({X: 0.5})
    clock.t = 3.01
    sched.tick(3.01)
    text = 'no command for plate_y at t=0.000s after 3.0 s (a controller stopped?)'
    assert io.take() == [
        ('error', text + '; stepping with zero torque for it'),
        ('status', text),
        ('run', (0.5, 0.0), 10),
        ('samples', 10 * MS, True),
    ]
    clock.t = 6.02  # step 1: nothing at all for 3.01 s
    sched.tick(6.02)
    text = 'no command for plate_x, plate_y at t=0.010s after 3.0 s (a controller stopped?)'
    assert io.take() == [('status', text), ('run', (0.0, 0.0), 10), ('samples', 20 * MS, True)]


def test_lockstep_stops_when_the_plant_diverged():
    sched, io, clock, counts = lockstep()
    sched.start(wall=0.0)
    io.take()
    io.ok = False  # the node failed the run inside plant_ok
    sched.on_commands({X: 1.0, Y: 1.0})
    assert io.take() == [('run', (1.0, 1.0), 10)] and counts['steps'] == 1


def test_frame_schedule_at_120_hz_on_the_1_ms_grid():
    # j / 120 Hz = 8.333 j ms -> steps 0, 8, 17, 25, 33, 42, 50 (round half to even: 8.333 -> 8)
    assert frame_steps(120.0, 1e-3, -1, 50) == [(0, 0), (1, 8), (2, 17), (3, 25), (4, 33), (5, 42), (6, 50)]
    assert frame_steps(120.0, 1e-3, 0, 10) == [(1, 8)]  # control period 0: steps 1..10
    assert frame_steps(120.0, 1e-3, 10, 20) == [(2, 17)]
    assert frame_steps(100.0, 1e-3, 0, 10) == [(1, 10)]  # a frame on the period's end


def test_lockstep_with_camera_renders_inside_the_period_and_waits_for_the_last_frames_estimate():
    sched, io, clock, counts = lockstep(frame_rate_hz=120.0, wait_estimates=True)
    clock.t = 0.0
    sched.start(wall=0.0)
    assert io.take() == [('frame', 0)]  # the frame at t = 0 precedes sample 0 ...
    sched.on_commands({X: 1.0, Y: 1.0})  # (no sample out yet: nothing to answer)
    assert io.take() == []
    sched.on_estimate(0)  # ... which goes out once its estimate is back
    assert io.take() == [('samples', 0, True)]
    clock.t = 0.01
    sched.on_commands({X: 0.5, Y: -0.5})
    # period 0 = steps 1..10: 8 steps, the frame of step 8 (8 ms), the 2 steps left
    assert io.take() == [('run', (0.5, -0.5), 8), ('frame', 8 * MS), ('run', (0.5, -0.5), 2)]
    sched.on_estimate(8 * MS - 1)  # an older frame's estimate releases nothing
    assert io.take() == []
    clock.t = 0.013
    sched.on_estimate(8 * MS)
    assert io.take() == [('samples', 10 * MS, True)]
    assert sched.estimate_wait_s == [0.0, pytest.approx(0.003)]  # frame 0's came at once
    sched.on_commands({X: 0.0, Y: 0.0})  # period 1 = steps 11..20: the frame of step 17
    assert io.take() == [('run', (0.0, 0.0), 7), ('frame', 17 * MS), ('run', (0.0, 0.0), 3)]


def test_lockstep_resends_the_awaited_frame_and_goes_on_without_its_estimate_after_the_timeout():
    sched, io, clock, counts = lockstep(frame_rate_hz=100.0, wait_estimates=True)
    clock.t = 0.0
    sched.start(wall=0.0)
    sched.on_estimate(0)
    clock.t = 1.0
    sched.on_commands({X: 0.5, Y: 0.5})
    # 100 Hz: the frame of step 10 is t_1 itself: the newest frame <= t_1, awaited before sample 1
    assert io.take() == [
        ('frame', 0),
        ('samples', 0, True),
        ('run', (0.5, 0.5), 10),
        ('frame', 10 * MS),
        ('run', (0.5, 0.5), 0),
    ]
    sched.tick(1.21)  # 0.21 s after the frame: sent again
    sched.tick(1.3)  # 0.09 s after the re-send: nothing
    assert io.take() == [('resend_frame',)] and counts['frame_resends'] == 1
    sched.tick(1.51)  # 0.51 s > estimate_timeout 0.5 s: sample 1 anyway
    calls = io.take()
    assert calls[0][0] == 'warning' and 'no vision estimate for the frame at 0.010 s after 0.5 s' in calls[0][1]
    assert calls[1:] == [('samples', 10 * MS, True)] and counts['estimates_missed'] == 1
    sched.on_estimate(10 * MS)  # the late estimate: nothing awaited any more
    assert io.take() == []
    sched.on_commands({X: 0.0, Y: 0.0})
    io.take()
    clock.t = sched.awaiting_since
    sched.tick(clock.t + 0.51)  # a second miss is counted, not logged again
    assert io.take() == [('samples', 20 * MS, True)] and counts['estimates_missed'] == 2


def test_lockstep_camera_without_waiting_publishes_frames_and_sends_the_next_sample_at_once():
    sched, io, clock, counts = lockstep(frame_rate_hz=120.0, wait_estimates=False)
    sched.start(wall=0.0)
    sched.on_commands({X: 0.0, Y: 0.0})
    assert io.take() == [
        ('frame', 0),
        ('samples', 0, True),
        ('run', (0.0, 0.0), 8),
        ('frame', 8 * MS),
        ('run', (0.0, 0.0), 2),
        ('samples', 10 * MS, True),
    ]


def test_lockstep_rejects_bad_configuration():
    with pytest.raises(ValueError, match='on_missing'):
        lockstep(on_missing='hold')
    with pytest.raises(ValueError, match='frame_rate_hz'):
        lockstep(wait_estimates=True)


# ---------------------------------------------------------------------- real time
def realtime(policy='zero', duration_s=0.0):
    io = FakeIO()
    counts = {'steps': 0, 'overruns': 0, 'max_overrun_ms': 0, 'stale_ticks': 0, 'max_command_age_ms': 0}
    stale = StaleCommandPolicy((X, Y), 0.3, policy, (0.01, 0.02), 30.0, 0.0)
    sched = RealtimeScheduler(io, counts, stale=stale, dt=1e-3, n_sub=10, max_catchup_steps=50, duration_s=duration_s)
    return sched, io, counts


def test_realtime_integrates_the_elapsed_wall_time_and_caps_a_stall():
    sched, io, counts = realtime(duration_s=0.5)
    sched.tick(9.0)  # not started: nothing at all
    sched.camera_tick(9.0)
    assert io.take() == []
    sched.start(wall=10.0)
    io.now_ns = 123
    sched.tick(10.0)  # t = 0: nothing to integrate; samples go out
    assert io.take() == [('samples', 123, True)] and counts['steps'] == 0 and sched.wall_start == 10.0
    sched.on_command(X, 0.5, 10.0)
    sched.on_command(Y, -0.25, 10.0)
    sched.tick(10.0078125)  # 7.8125 ms: 8 steps (to 10.008), commands 7.8 ms old
    assert io.take() == [('run', (0.5, -0.25), 8), ('samples', 123, True)]
    assert counts['steps'] == 1 and counts['max_command_age_ms'] == 7 and counts['stale_ticks'] == 0
    sched.tick(10.25)
    # 242 steps due, more than the 50 of realtime_max_catchup: 232 ms past the 10 ms period; 50
    # integrated, simulated time drops 192 ms; the commands (0.25 s old) are still held
    assert io.take() == [
        ('warning', 'real-time step overran by 232 ms; simulated time drops 192 ms'),
        ('run', (0.5, -0.25), 50),
        ('samples', 123, True),
    ]
    assert (counts['overruns'], counts['max_overrun_ms'], counts['max_command_age_ms']) == (1, 232, 250)
    sched.tick(10.5)
    # 250 steps due (240 ms late): counted, but the warning waits 2 s; the commands are 0.5 s old:
    # stale, the zero policy; t = 0.5 s of wall since the start = duration: the run ends
    assert io.take() == [('run', (0.0, 0.0), 50), ('samples', 123, True), ('finish',)]
    assert (counts['overruns'], counts['max_overrun_ms'], counts['stale_ticks']) == (2, 240, 1)
    assert counts['max_command_age_ms'] == 500 and counts['steps'] == 3


def test_realtime_stale_joint_is_levelled_from_the_joint_state():
    sched, io, counts = realtime(policy='level')
    sched.start(wall=0.0)
    sched.tick(0.0)
    io.take()
    io.joints = ((0.1, -0.2), (1.0, 0.5))  # angles (rad), rates (rad/s), joint x then y
    sched.tick(0.01)
    # no command ever: stale at once. Level PD at 30 rad/s: kp = I w^2, kd = 2 I w with I = 0.01
    # (x) and 0.02 (y): tau_x = -9 * 0.1 - 0.6 * 1.0 = -1.5; tau_y = -18 * -0.2 - 1.2 * 0.5 = 3.0
    (kind, tau, n), _ = io.take()
    assert kind == 'run' and n == 10 and tau == pytest.approx((-1.5, 3.0))
    assert counts['stale_ticks'] == 1 and counts['max_command_age_ms'] == 0  # no command: no age


def test_realtime_samples_and_frames_stop_when_the_plant_diverged():
    sched, io, counts = realtime()
    sched.start(wall=0.0)
    sched.camera_tick(0.0)  # before t = 0: no frame
    sched.tick(0.0)
    io.now_ns = 7
    sched.camera_tick(0.004)  # a frame of the plant advanced by 4 steps
    assert io.take() == [('samples', 0, True), ('run', (0.0, 0.0), 4), ('frame', 7)]
    io.ok = False
    sched.tick(0.01)
    sched.camera_tick(0.02)
    assert io.take() == [('run', (0.0, 0.0), 6), ('run', (0.0, 0.0), 10)]
    assert counts['steps'] == 1  # a frame's integration is not a period's step
