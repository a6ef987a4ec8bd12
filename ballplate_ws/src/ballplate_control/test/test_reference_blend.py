"""Run-time retargeting: the blend keeps x_d..x_d'''' continuous and its derivatives consistent."""

import numpy as np
import pytest

from ballplate_control.reference import ReferenceGenerator, blend, smoothstep9


class Poly:
    """A test trajectory with exact derivatives: x(t) = sum c_i t^i per axis."""

    def __init__(self, coeffs_x, coeffs_y):
        self.p = [np.polynomial.Polynomial(coeffs_x), np.polynomial.Polynomial(coeffs_y)]

    def sample(self, t):
        out = np.zeros((2, 5))
        for a, p in enumerate(self.p):
            for n in range(5):
                out[a, n] = p(t)
                p = p.deriv()
        return out


class Sine:
    def __init__(self, amp, w):
        self.amp, self.w = amp, w

    def sample(self, t):
        d = [np.sin(self.w * t), np.cos(self.w * t), -np.sin(self.w * t), -np.cos(self.w * t), np.sin(self.w * t)]
        row = np.array([self.amp * self.w**n * d[n] for n in range(5)])
        return np.vstack([row, 0.5 * row])


def test_smoothstep_end_conditions():
    # S(0)=0, S(1)=1 and the first four derivatives vanish at both ends (degree-9 smoothstep).
    poly = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
    assert poly(0) == 0 and poly(1) == pytest.approx(1.0)
    for _ in range(1, 5):
        poly = poly.deriv()
        assert poly(0) == pytest.approx(0) and poly(1) == pytest.approx(0, abs=1e-9)


def test_smoothstep_time_derivatives_match_finite_differences():
    T, u, h = 2.0, 0.37, 1e-4

    def s(t):
        return smoothstep9(t / T, T)

    for n in range(1, 5):
        fd = (s(u * T + h)[n - 1] - s(u * T - h)[n - 1]) / (2 * h)
        assert s(u * T)[n] == pytest.approx(fd, rel=1e-5)


def test_blend_is_leibniz_product_rule():
    old = Poly([0.1, 0.0, 0.3], [0.0, -0.2])
    new = Sine(0.06, 6.0)
    T, t0 = 1.5, 0.0
    h = 1e-4

    def r(t):
        return blend(old.sample(t), new.sample(t), smoothstep9((t - t0) / T, T))

    for t in (0.2, 0.75, 1.3):
        for n in range(1, 5):
            fd = (r(t + h)[:, n - 1] - r(t - h)[:, n - 1]) / (2 * h)
            np.testing.assert_allclose(r(t)[:, n], fd, rtol=2e-4, atol=1e-6)


def test_retarget_is_continuous_and_ends_on_the_new_trajectory():
    gen = ReferenceGenerator(Poly([0.1], [-0.1]), t0=0.0)
    before = gen.sample(2.0)
    gen.retarget(Sine(0.06, 6.0), t_now=2.0, blend_s=1.0)
    np.testing.assert_allclose(gen.sample(2.0), before, atol=1e-12)
    # after the blend, exactly the new trajectory with its time origin at the switch
    np.testing.assert_allclose(gen.sample(3.5), Sine(0.06, 6.0).sample(1.5), atol=1e-12)


def test_retarget_during_a_blend_starts_from_what_was_followed():
    gen = ReferenceGenerator(Poly([0.0], [0.0]))
    gen.retarget(Poly([0.1], [0.1]), t_now=1.0, blend_s=1.0)
    mid = gen.sample(1.5)
    gen.retarget(Poly([-0.1], [0.0]), t_now=1.5, blend_s=1.0)
    np.testing.assert_allclose(gen.sample(1.5), mid, atol=1e-12)
    np.testing.assert_allclose(gen.sample(2.6)[:, 0], [-0.1, 0.0], atol=1e-12)


def test_bad_blend_duration_rejected():
    gen = ReferenceGenerator(Poly([0.0], [0.0]))
    with pytest.raises(ValueError):
        gen.retarget(Poly([0.1], [0.1]), 0.0, float('nan'))


def _run_switches(switches, t_end, h):
    """Sample a generator on a grid of step h from 0 to t_end, a circle first, then each
    (t_s, trajectory, blend_s) of `switches` retargeted at its time: (times, samples)."""
    from ballplate_control.trajectories import make_trajectory

    gen = ReferenceGenerator(make_trajectory('circle', radius=0.1, omega=1.0), t0=0.0)
    times = np.arange(0.0, t_end, h)
    pending = list(switches)
    out = np.empty((len(times), 2, 5))
    for k, t in enumerate(times):
        while pending and t >= pending[0][0]:
            t_s, trajectory, blend_s = pending.pop(0)
            gen.retarget(trajectory, t_s, blend_s)
        out[k] = gen.sample(t)
    return times, out


def _derivative_defect(samples, h):
    """max over the grid and derivatives n = 1..4 of |x^(n) - central difference of x^(n-1)|,
    relative to the size of x^(n) (a jump in x^(n-1) shows as a defect of about jump / 2h)."""
    worst = 0.0
    for n in range(1, 5):
        fd = (samples[2:, :, n - 1] - samples[:-2, :, n - 1]) / (2 * h)
        scale = 1.0 + np.max(np.abs(samples[:, :, n]))
        worst = max(worst, float(np.max(np.abs(samples[1:-1, :, n] - fd)) / scale))
    return worst


def test_a_switch_of_kind_blends_continuously_to_the_fourth_derivative():
    """Circle -> figure eight -> stabilise (a fixed point, a step) by two switches, the second
    mid-blend: x_d..x_d'''' stay continuous and each is the time derivative of the one before
    (central differences on a 0.1 ms grid through both switches), and after the blend the
    reference is the new path with its time origin at the switch."""
    from ballplate_control.trajectories import make_trajectory

    eight = make_trajectory('figure8', size=0.1, omega=1.5)
    hold = make_trajectory('fixed', target=(0.05, -0.05), transition_s=0.0)
    h = 1e-4
    times, samples = _run_switches([(2.3, eight, 1.0), (2.8, hold, 0.8)], 4.0, h)
    # the 5th derivative jumps where a blend starts or ends (S^(5) != 0 there): O(h) = 1.5e-4 at
    # 0.1 ms; a jump J in the 4th derivative would show as J / 2h, 5000 J
    assert _derivative_defect(samples, h) < 1e-3
    # the blend starts where the circle is: at the first switch, the circle's stack
    circle = make_trajectory('circle', radius=0.1, omega=1.0)
    k = int(np.searchsorted(times, 2.3))
    np.testing.assert_allclose(samples[k], circle.sample(times[k]), atol=1e-9)
    # 0.8 s after the second switch, the fixed point itself, at rest
    np.testing.assert_allclose(samples[-1], hold.sample(times[-1] - 2.8), atol=1e-12)
    np.testing.assert_allclose(samples[-1][:, 0], [0.05, -0.05], atol=1e-12)


def test_the_continuity_check_sees_a_switch_without_a_blend():
    """The same switches with blend 0 (a step): the defect check above fails, as it must."""
    from ballplate_control.trajectories import make_trajectory

    h = 1e-4
    eight = make_trajectory('figure8', size=0.1, omega=1.5)
    _, samples = _run_switches([(2.3, eight, 0.0)], 2.6, h)
    assert _derivative_defect(samples, h) > 1.0
