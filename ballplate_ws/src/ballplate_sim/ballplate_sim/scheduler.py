"""The simulator's schedulers: what to publish when, when a step is complete, when to integrate.

Pure Python, no rclpy. The node (ballplate_sim.sim_node) wires them: it calls ``start``, ``tick``
and the event methods from its timers and subscriptions, and carries out what they ask through
the ``SimIO`` it implements (publish, integrate, render, end the run). Time is passed in: each
scheduler reads wall seconds (monotonic) from the ``clock`` it is given, so the tests drive them
with a fake clock and a fake IO and check the sequence of calls.

Lockstep (docs/graph.md, "Time"): the samples of step k (stamped k T) go out; once both joints'
commands for them are in, one control period is integrated and step k+1 goes out. A sample
unanswered for ``resend_period`` is re-sent (a best-effort sample lost on the wire costs time,
not the run); unanswered for ``command_timeout`` it is reported and the run ends
(``on_missing = 'abort'``) or steps on with zero torque for the missing joint (``'zero'``). With
the camera, the period is integrated in pieces up to each frame inside it (``frame_steps``), the
frame is published, and when the loop's ball state comes from the vision node
(``wait_estimates``) the next sample goes out only once the estimate of the period's last frame
is back (or ``estimate_timeout`` has passed, e.g. with the ball lost); the frame is re-sent every
``resend_period`` meanwhile. The samples at t = duration are published and nobody must answer
them: the record ends at ``duration``.

Real time: each tick integrates the wall time elapsed since the last (zero-order hold, the
torques the IO's stale-command policy gives), at most ``max_catchup_steps`` plant steps (after a
stall of the process, simulated time lags the wall clock rather than integrating the whole gap
open loop: an overrun, counted), and publishes the samples stamped with the ROS clock.

Both start through a ``StartGate``: the graph must have been ready ``START_SETTLE_S`` wall
seconds (a reader counted by discovery may still be matching its writer, and the first samples
would not reach it: seen with the recorder).
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableMapping, Sequence
from typing import Protocol

from ballplate_common.stale_policy import StaleCommandPolicy

#: Wall seconds the graph must have been ready before t = 0 (endpoint matching settles).
START_SETTLE_S = 0.5

WAIT, START, TIMEOUT = 'wait', 'start', 'timeout'
#: Wall seconds between two overrun warnings (a stalled machine overruns every tick).
OVERRUN_LOG_PERIOD_S = 2.0


def frame_steps(rate_hz: float, dt: float, after_step: int, last_step: int) -> list[tuple[int, int]]:
    """(frame index j, plant step) of the frames taken in plant steps after_step < step <= last_step.

    Frame j is at j / rate_hz, rounded to the nearest plant step; the rounding error is at most
    dt / 2. rate_hz <= 1 / dt keeps every frame on a step of its own. after_step = -1 includes
    the frame at t = 0.
    """
    steps_per_frame = 1.0 / (rate_hz * dt)
    j = max(0, int(math.floor(after_step / steps_per_frame)) - 1)
    out: list[tuple[int, int]] = []
    while True:
        step = int(round(j * steps_per_frame))
        if step > last_step:
            return out
        if step > after_step:
            out.append((j, step))
        j += 1


class StartGate:
    """Start once the graph has been ready for ``settle_s``; give up ``timeout_s`` after ``since``."""

    def __init__(self, settle_s: float, timeout_s: float, since: float) -> None:
        self.settle_s, self.timeout_s, self.since = settle_s, timeout_s, since
        self.ready_since: float | None = None

    def poll(self, ready: bool, wall: float) -> str:
        """START, TIMEOUT or WAIT, given whether the graph is ready now."""
        if not ready:
            self.ready_since = None  # settling starts again: a reader came and went
        else:
            if self.ready_since is None:
                self.ready_since = wall
            if wall - self.ready_since >= self.settle_s:
                return START
        if wall - self.since > self.timeout_s:
            return TIMEOUT
        return WAIT


class SimIO(Protocol):
    """What a scheduler asks of the node."""

    def publish_samples(self, stamp_ns: int, fresh: bool) -> None:
        """Publish the samples stamped stamp_ns: measured now (fresh) or the last ones again."""

    def run_plant(self, tau: tuple, n_steps: int) -> None:
        """Integrate n_steps plant steps under the torques tau (joint x, joint y), held."""

    def joint_state(self) -> tuple:
        """Real time: the plate's (angles, rates) now, joint x then y (rad, rad/s)."""

    def publish_frame(self, stamp_ns: int) -> None:
        """Render the plant's present state as the frame stamped stamp_ns and publish it."""

    def resend_frame(self) -> None:
        """Publish the last frame again."""

    def plant_ok(self) -> bool:
        """False once the plant diverged (the node has then ended the run)."""

    def ros_now_ns(self) -> int:
        """Real time: the stamp of a sample or frame taken now."""

    def end_run(self) -> None:
        """The run is complete."""

    def fail_run(self, text: str) -> None:
        """End the run with an error."""

    def log(self, level: str, text: str) -> None:
        """level: 'info', 'warning' or 'error'."""

    def set_error_status(self, text: str) -> None:
        """The run goes on in an error state (shown on /diagnostics)."""


class LockstepScheduler:
    """One sample at a time, released by its commands (and the vision estimate of its frames).

    Counters it keeps in ``counts`` (the node's dict, shared with its own): steps, resends and,
    with the camera, frame_resends and estimates_missed. Wall-time figures for the exit summary:
    ``answer_s`` (a step's samples to both commands), ``integrate_s`` (one period's integration,
    frames rendered included), ``estimate_wait_s`` (a period's last frame to its estimate).
    """

    def __init__(
        self,
        io: SimIO,
        clock: Callable[[], float],
        counts: MutableMapping[str, int],
        *,
        joints: Sequence[str],
        period_ns: int,
        n_sub: int,
        dt: float,
        duration_s: float,
        command_timeout_s: float,
        resend_period_s: float,
        on_missing: str,
        frame_rate_hz: float | None = None,
        wait_estimates: bool = False,
        estimate_timeout_s: float = 0.5,
    ) -> None:
        if on_missing not in ('abort', 'zero'):
            raise ValueError(f"on_missing must be 'abort' or 'zero', got {on_missing!r}")
        if wait_estimates and frame_rate_hz is None:
            raise ValueError('wait_estimates needs frames (frame_rate_hz)')
        self.io, self.clock, self.counts = io, clock, counts
        self.joints = tuple(joints)
        self.period_ns, self.n_sub, self.dt = int(period_ns), int(n_sub), float(dt)
        self.dt_ns = int(round(dt * 1e9))
        self.duration_s = duration_s
        self.command_timeout_s, self.resend_period_s = command_timeout_s, resend_period_s
        self.on_missing = on_missing
        self.frame_rate_hz, self.wait_estimates = frame_rate_hz, wait_estimates
        self.estimate_timeout_s = estimate_timeout_s
        self.started = False
        self.wall_start: float | None = None  # wall time of t = 0
        self.k = 0  # the step whose samples are out
        self.commands: dict[str, float] = {}  # joint -> effort for step k
        self.step_started_wall = self.sample_sent_wall = 0.0
        self.missing_reported = False
        self.awaiting_ns: int | None = None  # the frame whose estimate releases the next sample
        self.awaiting_since = self.frame_sent_wall = 0.0
        self.answer_s: list[float] = []
        self.integrate_s: list[float] = []
        self.estimate_wait_s: list[float] = []

    def now_ns(self) -> int:
        """The stamp of step k: simulated time, k control periods."""
        return self.k * self.period_ns

    # ------------------------------------------------------------------ events
    def start(self, wall: float) -> None:
        """t = 0: the frame at t = 0 precedes sample 0, which goes out (or waits for its estimate)."""
        self.started = True
        self.wall_start = wall
        if self.frame_rate_hz is not None:
            self._frame_taken(0)
        self._release_period()

    def on_commands(self, accepted: dict) -> None:
        """Commands the gate accepted for step k (joint -> effort); both in: integrate the period."""
        if not self.started:
            return
        self.commands.update(accepted)
        if self.awaiting_ns is None and len(self.commands) == len(self.joints):
            self._advance()

    def on_estimate(self, stamp_ns: int) -> None:
        """A vision estimate stamped stamp_ns: the awaited frame's (or a newer) releases the sample."""
        if self.awaiting_ns is None or stamp_ns < self.awaiting_ns:
            return
        self.estimate_wait_s.append(self.clock() - self.awaiting_since)
        self.awaiting_ns = None
        self._after_period()

    def tick(self, wall: float) -> None:
        """The watchdog (every 10 ms wall): re-sends, and what a timeout decides."""
        if not self.started:
            return
        if self.awaiting_ns is not None:
            if wall - self.awaiting_since > self.estimate_timeout_s:
                self.counts['estimates_missed'] += 1
                if self.counts['estimates_missed'] == 1:
                    self.io.log(
                        'warning',
                        f'no vision estimate for the frame at {self.awaiting_ns * 1e-9:.3f} s '
                        f'after {self.estimate_timeout_s} s (ball lost?): going on without it '
                        '(counted in estimates_missed)',
                    )
                self.awaiting_ns = None
                self._after_period()
            elif wall - self.frame_sent_wall > self.resend_period_s:
                self.counts['frame_resends'] += 1
                self.io.resend_frame()
                self.frame_sent_wall = wall
            return
        waited = wall - self.step_started_wall
        if waited > self.command_timeout_s:
            missing = sorted(set(self.joints) - set(self.commands))
            text = (
                f'no command for {", ".join(missing)} at t={self.k * self.period_ns * 1e-9:.3f}s '
                f'after {waited:.1f} s (a controller stopped?)'
            )
            if self.on_missing == 'abort':
                self.io.fail_run(text)
                return
            if not self.missing_reported:
                self.io.log('error', text + '; stepping with zero torque for it')
                self.missing_reported = True
            self.io.set_error_status(text)
            for name in missing:
                self.commands[name] = 0.0
            self._advance()
        elif wall - self.sample_sent_wall > self.resend_period_s:
            self.counts['resends'] += 1
            self.io.publish_samples(self.now_ns(), False)
            self.sample_sent_wall = wall

    # ------------------------------------------------------------------ steps
    def _send_step(self) -> None:
        self.commands = {}
        self.step_started_wall = self.sample_sent_wall = self.clock()
        self.io.publish_samples(self.now_ns(), True)

    def _advance(self) -> None:
        """Both commands in: integrate the period k -> k + 1, then release the next sample."""
        self.answer_s.append(self.clock() - self.step_started_wall)
        tau = tuple(self.commands[name] for name in self.joints)
        self.commands = {}
        t_run = self.clock()
        self._integrate_with_frames(tau, self.k * self.n_sub, self.n_sub)
        self.integrate_s.append(self.clock() - t_run)
        self.k += 1
        self.counts['steps'] += 1
        if self.io.plant_ok():
            self._release_period()

    def _release_period(self) -> None:
        """Send the next sample, or wait until the vision estimate of the last frame is back."""
        if self.awaiting_ns is None:
            self._after_period()

    def _after_period(self) -> None:
        if self.duration_s and self.k * self.period_ns * 1e-9 >= self.duration_s - 1e-12:
            # The final sample is published so the record ends at `duration`; nobody must answer it.
            self.io.publish_samples(self.now_ns(), True)
            self.io.end_run()
            return
        self._send_step()

    def _integrate_with_frames(self, tau: tuple, first_step: int, n_steps: int) -> None:
        """Integrate n_steps from plant step first_step, stopping at each frame time to render it."""
        if self.frame_rate_hz is None:
            self.io.run_plant(tau, n_steps)
            return
        done = 0
        for _, step in frame_steps(self.frame_rate_hz, self.dt, first_step, first_step + n_steps):
            self.io.run_plant(tau, step - first_step - done)
            done = step - first_step
            self._frame_taken(step * self.dt_ns)
        self.io.run_plant(tau, n_steps - done)

    def _frame_taken(self, stamp_ns: int) -> None:
        self.io.publish_frame(stamp_ns)
        self.frame_sent_wall = self.clock()
        if self.wait_estimates:
            self.awaiting_ns = stamp_ns
            self.awaiting_since = self.frame_sent_wall


class RealtimeScheduler:
    """A wall timer steps the plant; the last commands are held in between (zero-order hold),
    a stale one replaced by ``stale``'s policy (ballplate_common.stale_policy; docs/graph.md, "Stalls").

    Counters in ``counts``: steps (ticks that integrated), overruns and max_overrun_ms (how far a
    tick came after its period, beyond the catch-up limit), stale_ticks (integrations with a joint's
    command stale) and max_command_age_ms (the oldest command held, from the start on).
    """

    def __init__(
        self,
        io: SimIO,
        counts: MutableMapping[str, int],
        *,
        stale: StaleCommandPolicy,
        dt: float,
        n_sub: int,
        max_catchup_steps: int,
        duration_s: float,
    ) -> None:
        self.io, self.counts, self.stale = io, counts, stale
        self.dt, self.n_sub, self.max_catchup_steps = float(dt), int(n_sub), int(max_catchup_steps)
        self.duration_s = duration_s
        self.started = False
        self.last_wall: float | None = None  # wall time the plant has been integrated to
        self.wall_start: float | None = None  # wall time of t = 0
        self.overrun_logged = -math.inf

    def start(self, wall: float) -> None:
        """The graph is ready: this tick and the next integrate and publish (t = 0 at the first)."""
        self.started = True

    def advance(self, wall: float) -> int:
        """Integrate up to wall time under the held commands; the number of plant steps taken.
        The first call only sets t = 0."""
        if self.last_wall is None:
            self.last_wall = self.wall_start = wall
            return 0
        n = int(round((wall - self.last_wall) / self.dt))
        if n <= 0:
            return 0
        self.last_wall += n * self.dt
        if n > self.max_catchup_steps:
            # The process stalled (scheduler, swap): integrating the whole gap open loop under a
            # stale command would fling the ball; let simulated time lag the wall clock instead.
            self.counts['overruns'] += 1
            late_ms = (n - self.n_sub) * self.dt * 1e3
            self.counts['max_overrun_ms'] = max(self.counts['max_overrun_ms'], int(late_ms))
            if wall - self.overrun_logged >= OVERRUN_LOG_PERIOD_S:
                self.overrun_logged = wall
                self.io.log(
                    'warning',
                    f'real-time step overran by {late_ms:.0f} ms; simulated time drops '
                    f'{(n - self.max_catchup_steps) * self.dt * 1e3:.0f} ms',
                )
            n = self.max_catchup_steps
        self.io.run_plant(self.held_torques(wall, *self.io.joint_state()), n)
        return n

    def on_command(self, joint: str, effort: float, wall: float) -> None:
        """A command the gate accepted, received at wall: held from now on."""
        self.stale.accepted(joint, effort, wall)

    def held_torques(self, wall: float, angles: Sequence[float], rates: Sequence[float]) -> tuple:
        """Each joint's last accepted command while it is fresh; once older than the policy's
        timeout: zero, or level (PD to the plate's zero angle from the joint state, held over the
        tick as a driver's cycle would, plus the running mean of the joint's commands as
        feed-forward)."""
        tau, stale = [], False
        for i, joint in enumerate(self.stale.joints):
            age = self.stale.age(joint, wall)
            if math.isfinite(age) and self.started:
                self.counts['max_command_age_ms'] = max(self.counts['max_command_age_ms'], int(age * 1e3))
            torque, joint_stale = self.stale.torque(i, wall, float(angles[i]), float(rates[i]))
            tau.append(torque)
            stale = stale or joint_stale
        if stale and self.started:
            self.counts['stale_ticks'] += 1
        return tuple(tau)

    def tick(self, wall: float) -> None:
        """The period timer: integrate to now, publish the samples, end at duration."""
        if not self.started:
            return
        first = self.last_wall is None
        if self.advance(wall) > 0:
            self.counts['steps'] += 1
        if not first and not self.io.plant_ok():
            return
        self.io.publish_samples(self.io.ros_now_ns(), True)
        if self.duration_s and self.wall_start is not None and wall - self.wall_start >= self.duration_s:
            self.io.end_run()

    def camera_tick(self, wall: float) -> None:
        """The frame timer: a frame of the plant advanced to now (nothing before t = 0)."""
        if self.last_wall is None:
            return
        self.advance(wall)
        if self.io.plant_ok():
            self.io.publish_frame(self.io.ros_now_ns())
