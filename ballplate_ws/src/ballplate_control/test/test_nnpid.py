"""NN-PID compensator (Sect. 3.2): forward pass, back-propagation, momentum rules, pre-training."""

import math

import numpy as np
import pytest

from ballplate_control.nnpid import PidNetwork, momentum_step, n_params


def tau_nn(net, e, ie, de):
    kp, ki, kd = net.forward(e, ie, de)
    return kp * e + ki * ie + kd * de  # eq. 28


def test_forward_is_tanh_hidden_linear_output():
    net = PidNetwork(hidden=5, seed=3, input_scale=(0.1, 0.2, 0.5))
    p = np.asarray(net.params)
    W1, b1 = p[:15].reshape(5, 3), p[15:20]
    W2, b2 = p[20:35].reshape(3, 5), p[35:]
    s = np.array([0.02, -0.01, 0.3]) / np.array([0.1, 0.2, 0.5])
    hidden = 2.0 / (1.0 + np.exp(-2.0 * (W1 @ s + b1))) - 1.0  # eq. 31 as printed
    assert net.forward(0.02, -0.01, 0.3) == pytest.approx(W2 @ hidden + b2, rel=1e-12)
    assert n_params(5) == 38


@pytest.mark.parametrize('scale', [(1.0, 1.0, 1.0), (0.05, 0.02, 0.3)])
def test_backprop_matches_central_differences_for_every_parameter(scale):
    net = PidNetwork(hidden=5, init_scale=0.8, seed=11, input_scale=scale)
    e, ie, de = 0.04, -0.03, 0.25
    net.forward(e, ie, de)
    grads = net.backprop([e, ie, de])  # eqs. 46-48: d tau_NN / d phi
    h = 1e-6
    for i in range(len(net.params)):
        saved = net.params[i]
        net.params[i] = saved + h
        up = tau_nn(net, e, ie, de)
        net.params[i] = saved - h
        down = tau_nn(net, e, ie, de)
        net.params[i] = saved
        fd = (up - down) / (2 * h)
        assert grads[i] == pytest.approx(fd, rel=1e-6, abs=1e-10), f'parameter {i}'


def test_momentum_readings_on_a_hand_computed_two_step_example():
    # w0 = 1, gradients 0.5 then -0.2, eta = 0.3, alpha = 0.6
    w, mem = [1.0], [0.0]
    momentum_step(w, [0.5], mem, 0.3, 0.6, 'paper')
    assert w[0] == pytest.approx(0.85)  # 1 - 0.3*0.5 + 0.6*0
    momentum_step(w, [-0.2], mem, 0.3, 0.6, 'paper')
    assert w[0] == pytest.approx(1.21)  # 0.85 + 0.06 + 0.6*0.5 (previous gradient)
    w, mem = [1.0], [0.0]
    momentum_step(w, [0.5], mem, 0.3, 0.6, 'classic')
    assert w[0] == pytest.approx(0.85)  # step -0.15
    momentum_step(w, [-0.2], mem, 0.3, 0.6, 'classic')
    assert w[0] == pytest.approx(0.82)  # step 0.06 + 0.6*(-0.15) = -0.03
    with pytest.raises(ValueError):
        momentum_step(w, [0.1], mem, 0.3, 0.6, 'nesterov')


@pytest.mark.parametrize('seed', [0, 1, 2, 7])
def test_pretraining_reaches_the_hand_tuned_gains(seed):
    net = PidNetwork(seed=seed)
    worst = net.pretrain((1.0, 1.0, 0.1), (0.15, 0.1, 1.0), tolerance=1e-3, seed=seed)
    assert worst < 1e-3
    # on inputs it never saw, inside the same box: within 2e-3 of (1.0, 1.0, 0.1)
    rng = np.random.default_rng(100 + seed)
    for e, ie, de in rng.uniform(-1, 1, size=(50, 3)) * (0.15, 0.1, 1.0):
        assert net.forward(e, ie, de) == pytest.approx([1.0, 1.0, 0.1], abs=2e-3)


def test_initial_weights_are_seeded():
    assert PidNetwork(seed=4).params == PidNetwork(seed=4).params
    assert PidNetwork(seed=4).params != PidNetwork(seed=5).params
    assert max(abs(v) for v in PidNetwork(seed=4, init_scale=0.2).params) <= 0.2


def test_weight_norm_flags_non_finite():
    net = PidNetwork(seed=0)
    assert math.isfinite(net.weight_norm())
    net.params[3] = math.nan
    assert math.isnan(net.weight_norm())


@pytest.mark.parametrize(
    'kwargs', [{'hidden': 0}, {'input_scale': (1.0, 0.0, 1.0)}, {'input_scale': (1.0, 1.0)}, {'init_scale': -1.0}]
)
def test_bad_network_parameters(kwargs):
    with pytest.raises(ValueError):
        PidNetwork(**kwargs)
