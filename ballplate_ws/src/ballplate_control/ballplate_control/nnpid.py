"""NN-tuned PID compensator of Sect. 3.2 (eqs. 28-52).

A 3-H-3 network (H = 5 in the paper) maps S = [e, int e dt, e'] (eq. 29, optionally scaled) through
a tanh hidden layer (eq. 31) and a linear output layer (eq. 32) to [Kp, Ki, Kd] (eq. 30), and the
compensator torque is tau_NN = Kp e + Ki int e + Kd e' (eq. 28). Weights follow online gradient
descent on E = 1/2 e^2 (eq. 34) through the chain of eqs. 39-52, with the plant Jacobian replaced
by the sign of a finite difference (eq. 44).

The network is plain Python on flat lists: for 38 parameters numpy's per-call overhead outweighs
its arithmetic (bench/bench_control.py measures both). Parameter layout of ``PidNetwork.params``::

    [0, 3H)      w_ji, hidden j from input i, index j*3 + i
    [3H, 4H)     b_j
    [4H, 7H)     w_kj, output k from hidden j, index 4H + k*H + j
    [7H, 7H+3)   b_k
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np

N_IN = 3
N_OUT = 3
MOMENTUM_RULES = ('paper', 'classic')


def n_params(hidden: int) -> int:
    return N_IN * hidden + hidden + N_OUT * hidden + N_OUT


def momentum_step(params: list, grads: Sequence[float], memory: list, eta: float, alpha: float, rule: str) -> None:
    """One update of eqs. 35-38, in place on ``params`` and ``memory``.

    'paper'   (as printed): w(n+1) = w(n) - eta dw(n) + alpha dw(n-1); memory holds dw(n-1), the
              previous *gradient*.
    'classic' (usual momentum): Delta w(n) = -eta dw(n) + alpha Delta w(n-1); w(n+1) = w(n) +
              Delta w(n); memory holds Delta w(n-1), the previous *step*.
    Memory starts at zero (dw(-1) = Delta w(-1) = 0).
    """
    # list comprehensions over zip: several times faster than an indexed loop in CPython
    if rule == 'paper':
        params[:] = [w - eta * g + alpha * m for w, g, m in zip(params, grads, memory, strict=True)]
        memory[:] = grads
    elif rule == 'classic':
        memory[:] = [alpha * m - eta * g for g, m in zip(grads, memory, strict=True)]
        params[:] = [w + d for w, d in zip(params, memory, strict=True)]
    else:
        raise ValueError(f'unknown momentum rule {rule!r}; known: {", ".join(MOMENTUM_RULES)}')


class PidNetwork:
    """The 3-H-3 tanh/linear network of Fig. 4 with its forward pass and back-propagation."""

    def __init__(
        self, hidden: int = 5, init_scale: float = 0.5, seed: int = 0, input_scale: Sequence[float] = (1.0, 1.0, 1.0)
    ) -> None:
        if int(hidden) != hidden or hidden < 1:
            raise ValueError(f'hidden layer size must be a positive integer, got {hidden!r}')
        if not (math.isfinite(init_scale) and init_scale >= 0.0):
            raise ValueError(f'init_scale must be finite and >= 0, got {init_scale!r}')
        scale = [float(v) for v in input_scale]
        if len(scale) != N_IN or not all(math.isfinite(v) and v > 0.0 for v in scale):
            raise ValueError(f'input_scale must be 3 finite positive numbers, got {list(input_scale)!r}')
        self.hidden = int(hidden)
        self.input_scale = tuple(scale)
        self._inv_scale = tuple(1.0 / v for v in scale)
        rng = random.Random(seed)  # seedable, independent of numpy's global state
        self.params = [rng.uniform(-init_scale, init_scale) for _ in range(n_params(self.hidden))]
        H = self.hidden
        self.o_b1, self.o_w2, self.o_b2 = 3 * H, 4 * H, 7 * H
        self._s = [0.0, 0.0, 0.0]  # scaled inputs of the last forward pass
        self._h = [0.0] * H  # hidden activations of the last forward pass

    # ------------------------------------------------------------------ forward / backward
    def forward(self, e: float, ie: float, de: float) -> list:
        """phi = [Kp, Ki, Kd] before any clamp (eqs. 29-32); caches activations for ``backprop``."""
        p, H = self.params, self.hidden
        inv = self._inv_scale
        s0, s1, s2 = e * inv[0], ie * inv[1], de * inv[2]
        self._s[0], self._s[1], self._s[2] = s0, s1, s2
        h = self._h
        ob1 = self.o_b1
        tanh = math.tanh
        for j in range(H):
            q = 3 * j
            h[j] = tanh(p[q] * s0 + p[q + 1] * s1 + p[q + 2] * s2 + p[ob1 + j])  # eq. 31
        out = []
        ow2, ob2 = self.o_w2, self.o_b2
        for k in range(N_OUT):
            acc = p[ob2 + k]
            q = ow2 + k * H
            for j in range(H):
                acc += p[q + j] * h[j]
            out.append(acc)  # eq. 32
        return out

    def backprop(self, dphi: Sequence[float]) -> list:
        """d(L)/d(params) for a scalar L with dL/dphi_k = dphi[k], at the last forward pass.

        Eqs. 39-42 with eqs. 49-52: dS_k/dw_kj = phi_j, dS_k/db_k = 1, dS_k/dphi_j = w_kj,
        dphi_j/dS_j = 1 - phi_j^2, dS_j/dw_ji = S_i (the scaled input), dS_j/db_j = 1.
        With dphi = [e, int e, e'] (eqs. 46-48) this is d tau_NN/d params.
        """
        p, H = self.params, self.hidden
        h, s = self._h, self._s
        grads = [0.0] * len(p)
        ob1, ow2, ob2 = self.o_b1, self.o_w2, self.o_b2
        d0, d1, d2 = dphi[0], dphi[1], dphi[2]
        grads[ob2], grads[ob2 + 1], grads[ob2 + 2] = d0, d1, d2
        s0, s1, s2 = s
        for j in range(H):
            hj = h[j]
            grads[ow2 + j] = d0 * hj
            grads[ow2 + H + j] = d1 * hj
            grads[ow2 + 2 * H + j] = d2 * hj
            back = d0 * p[ow2 + j] + d1 * p[ow2 + H + j] + d2 * p[ow2 + 2 * H + j]
            dj = back * (1.0 - hj * hj)
            q = 3 * j
            grads[q] = dj * s0
            grads[q + 1] = dj * s1
            grads[q + 2] = dj * s2
            grads[ob1 + j] = dj
        return grads

    # ------------------------------------------------------------------ health
    def weight_norm(self) -> float:
        """Euclidean norm of all weights and biases (nan if any is non-finite)."""
        norm = math.hypot(*self.params)  # one C call; inf/nan propagate
        return norm if math.isfinite(norm) else math.nan

    # ------------------------------------------------------------------ offline pre-training
    def pretrain(
        self,
        target: Sequence[float],
        input_range: Sequence[float],
        samples: int = 256,
        epochs: int = 1500,
        learning_rate: float = 0.5,
        momentum: float = 0.9,
        tolerance: float = 1e-3,
        seed: int = 0,
    ) -> float:
        """Supervised regression so that phi(S) = target over the input box (end of Sect. 3.2).

        Inputs are drawn uniformly from +-input_range (raw units, before ``input_scale``), plus the
        origin. The output biases start at the batch-mean fit; then full-batch gradient descent
        with classic momentum on the mean squared error over all weights and biases runs until the
        largest absolute output error on the batch is below ``tolerance`` or ``epochs`` run out;
        in the latter case the (linear) output layer is then solved by least squares on the batch,
        which fits a constant target exactly. Returns the largest absolute output error on the
        batch afterwards.
        """
        H = self.hidden
        rng = np.random.default_rng(seed)
        half = np.asarray([float(v) for v in input_range])
        if half.shape != (N_IN,) or not np.all(np.isfinite(half)) or np.any(half < 0):
            raise ValueError(f'pretrain input_range must be 3 finite numbers >= 0, got {list(input_range)!r}')
        raw = rng.uniform(-1.0, 1.0, size=(int(samples), N_IN)) * half
        raw = np.vstack([np.zeros((1, N_IN)), raw])
        S = raw / np.asarray(self.input_scale)
        T = np.asarray([float(v) for v in target])
        p = np.asarray(self.params)
        W1 = p[: 3 * H].reshape(H, N_IN).copy()
        b1 = p[3 * H : 4 * H].copy()
        W2 = p[4 * H : 7 * H].reshape(N_OUT, H).copy()
        b2 = p[7 * H :].copy()
        # warm start: the output biases that fit the target on average with the initial weights
        b2 = T - (np.tanh(S @ W1.T + b1) @ W2.T).mean(axis=0)
        vel = [np.zeros_like(a) for a in (W1, b1, W2, b2)]
        n = S.shape[0]

        def worst_error() -> float:
            return float(np.max(np.abs(np.tanh(S @ W1.T + b1) @ W2.T + b2 - T)))

        for _ in range(int(epochs)):
            Hid = np.tanh(S @ W1.T + b1)
            err = Hid @ W2.T + b2 - T  # (n, 3)
            if float(np.max(np.abs(err))) < tolerance:
                break
            gW2 = err.T @ Hid / n
            gb2 = err.mean(axis=0)
            dH = (err @ W2) * (1.0 - Hid * Hid)
            gW1 = dH.T @ S / n
            gb1 = dH.mean(axis=0)
            for v, g, a in zip(vel, (gW1, gb1, gW2, gb2), (W1, b1, W2, b2), strict=True):
                v *= momentum
                v -= learning_rate * g
                a += v
        worst = worst_error() if np.all(np.isfinite(W1)) and np.all(np.isfinite(W2)) else math.inf
        if not worst < tolerance:
            if not (np.all(np.isfinite(W1)) and np.all(np.isfinite(b1))):
                W1 = p[: 3 * H].reshape(H, N_IN).copy()
                b1 = p[3 * H : 4 * H].copy()
            design = np.hstack([np.tanh(S @ W1.T + b1), np.ones((n, 1))])
            sol, *_ = np.linalg.lstsq(design, np.tile(T, (n, 1)), rcond=None)
            W2 = sol[:H].T.copy()
            b2 = sol[H].copy()
            worst = worst_error()
        self.params = [float(v) for v in np.concatenate([W1.ravel(), b1, W2.ravel(), b2])]
        return worst
