"""Mode ``adaptive`` (issue 14): AFL plus the inverse dynamics of a plant model that is refitted
online from what the controller measures and commands.

    from ballplate_control.adaptive import AdaptiveFeedforward
    learner = AdaptiveFeedforward(trajectory, design, config.adaptive, period, n, model_for)
    law = AxisController(axis, 'adaptive', config, design, seed, feedforward=learner.table)
    # each control instant k, in this order:
    learner.observe(state, rate)          # (x, y, theta_x, theta_y) as measured, and their rates
    new = learner.update(k)               # a new table when a fit was due and succeeded, else None
    if new is not None: law.feedforward = new
    ...                                   # both axes' commands from the laws
    learner.command(tau)                  # (tau_x, tau_y) held over [t_k, t_k+1)

The table starts as the design model's inverse along the reference (the learning-off twin,
``adaptive.learn: false``, keeps it). From ``adaptive.start`` on, every ``adaptive.every``
seconds, the parameters are refitted on the latest ``adaptive.window`` seconds by equation error
(ballplate_control.model_fit, each fit starting from the previous estimate), the inverse is
solved again with them and swapped in. Everything happens at control instants decided by k
alone, so a run is a pure function of its inputs (a seed, a plant): deterministic.

Guards: the fitted rigid-body factors stay within exp(+-adaptive.limit); a window whose ball
accelerations spread less than ``adaptive.min_excitation`` (a ball at rest) teaches nothing and
is skipped; a fit or a re-solve that fails (a singular inverse, a model the reference cannot be
followed with) keeps the previous table, and says so once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ballplate_common.params import PlantParams

from .config import AdaptiveSection
from .inverse_dynamics import HoldFeedforward, solve_table
from .model_fit import FitResult, ModelFactory, SampleLog, fit_factors, parameter_names

#: a fit that moves no entry of the estimate by more than this (1e-4 in a log-factor: 0.01 %)
#: keeps the table: re-solving it would change the feedforward by less than the fit's own noise
RESOLVE_TOLERANCE = 1e-4


@dataclass(frozen=True)
class FitRecord:
    t: float  #: s, the control instant of the fit
    #: 'swapped' (a new table), 'kept' (the estimate moved less than RESOLVE_TOLERANCE), 'skipped'
    #: (too little excitation) or 'failed'
    outcome: str
    factors: dict  #: the estimate after it (rigid-body factors, non-ideal values)
    rms: float  #: the fit's scaled residual RMS (nan unless a fit ran)
    detail: str = ''


class AdaptiveFeedforward:
    """The feedforward table of mode adaptive and the learning that replaces it (module doc)."""

    def __init__(
        self,
        trajectory,
        design: PlantParams,
        section: AdaptiveSection,
        period: float,
        n_samples: int,
        model_for: ModelFactory,
        hold: str = 'mean',
    ) -> None:
        self.trajectory, self.design, self.section = trajectory, design, section
        self.period, self.n_samples, self.model_for, self.hold = period, n_samples, model_for, hold
        self.table, self.inverse = solve_table(trajectory, model_for(design), period, n_samples, hold)
        self.log = SampleLog(n_samples)
        self.x = np.zeros(len(parameter_names(section.non_ideal)))
        self.next_fit = section.start
        self.history: list[FitRecord] = []
        self.last_fit: FitResult | None = None
        self.failure_reported = False

    def observe(self, state, rate) -> None:
        self.log.add_state(state, rate)

    def command(self, tau) -> None:
        self.log.add_command(tau)

    def factors(self) -> dict:
        return {} if self.last_fit is None else self.last_fit.factors()

    def update(self, k: int) -> HoldFeedforward | None:
        """At control instant k (after observe, before command): fit and re-solve when due."""
        sec = self.section
        t = k * self.period
        if not sec.learn or t < self.next_fit - 1e-9:
            return None
        self.next_fit += sec.every
        states, rates, commands = self.log.window(int(round(sec.window / self.period)))
        d = sec.ball_delay_holds
        if d:  # the ball measured at t_k+d is the ball at t_k: pair it with the plate at t_k
            states[:-d, :2], rates[:-d, :2] = states[d:, :2], rates[d:, :2]
            states, rates, commands = states[:-d], rates[:-d], commands[:-d]
        if commands.shape[0] < 2 * self.x.size + sec.horizon:
            return None
        ball_acceleration = np.diff(rates[:, :2], axis=0) / self.period
        if float(np.max(np.std(ball_acceleration, axis=0))) < sec.min_excitation:
            self.history.append(FitRecord(t, 'skipped', self.factors(), float('nan'), 'ball at rest'))
            return None
        try:
            fit = fit_factors(
                self.model_for,
                self.design,
                states,
                rates,
                commands,
                self.period,
                start=self.x,
                horizon=sec.horizon,
                limit=sec.limit,
                non_ideal=sec.non_ideal,
            )
            if np.max(np.abs(fit.x - self.x)) <= RESOLVE_TOLERANCE:
                self.x, self.last_fit = fit.x, fit
                self.history.append(FitRecord(t, 'kept', fit.factors(), fit.rms, 'estimate unchanged'))
                return None
            # Newton from the previous model's solution: a nearby model's takes 1-2 steps, not 5
            table, inverse = solve_table(
                self.trajectory, self.model_for(fit.params), self.period, self.n_samples, self.hold, self.inverse
            )
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
            detail = f'{type(exc).__name__}: {exc}'
            self.history.append(FitRecord(t, 'failed', self.factors(), float('nan'), detail))
            return None
        self.x, self.last_fit, self.table, self.inverse = fit.x, fit, table, inverse
        self.history.append(FitRecord(t, 'swapped', fit.factors(), fit.rms))
        return table

    def failure_message(self) -> str:
        """The first failed fit, once ('' when none, or already said)."""
        if self.failure_reported:
            return ''
        for record in self.history:
            if record.outcome == 'failed':
                self.failure_reported = True
                return f'adaptive: the fit at t = {record.t:.2f} s failed ({record.detail}); the previous table kept'
        return ''
