"""A small fully connected network in numpy: ReLU MLP, weighted MSE, Adam. Deterministic for a seed."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MLP:
    """Weights ``W[i] [n_in, n_out]`` and biases ``b[i] [n_out]`` (float32); ReLU between layers."""

    W: list[np.ndarray] = field(default_factory=list)
    b: list[np.ndarray] = field(default_factory=list)

    @classmethod
    def init(cls, sizes: list[int], rng: np.random.Generator) -> "MLP":
        W, b = [], []
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            W.append((rng.standard_normal((n_in, n_out)) * np.sqrt(2.0 / n_in)).astype(np.float32))
            b.append(np.zeros(n_out, np.float32))
        W[-1] *= 0.1
        return cls(W, b)

    def forward(self, x: np.ndarray, keep: bool = False):
        """Output ``[N, n_out]``; with ``keep`` also every layer's activations (for backprop)."""
        acts = [x]
        h = x
        for i, (w, b) in enumerate(zip(self.W, self.b)):
            h = h @ w + b
            if i < len(self.W) - 1:
                h = np.maximum(h, 0.0)
            acts.append(h)
        return (h, acts) if keep else h

    def hidden(self, x: np.ndarray) -> np.ndarray:
        """The last hidden layer's activations ``[N, H]`` (input of the variance head)."""
        return self.forward(x, keep=True)[1][-2]

    def backward(self, acts: list[np.ndarray], grad_out: np.ndarray):
        gW, gb = [None] * len(self.W), [None] * len(self.W)
        g = grad_out
        for i in range(len(self.W) - 1, -1, -1):
            gW[i] = acts[i].T @ g
            gb[i] = g.sum(0)
            if i > 0:
                g = (g @ self.W[i].T) * (acts[i] > 0)
        return gW, gb


class Adam:
    """Adam on a list of arrays, updated in place."""

    def __init__(self, params: list[np.ndarray], lr: float = 1e-3, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8):
        self.params, self.lr, self.b1, self.b2, self.eps = params, lr, b1, b2, eps
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]
        self.t = 0

    def step(self, grads: list[np.ndarray], lr: float | None = None, weight_decay: float = 0.0) -> None:
        self.t += 1
        lr = self.lr if lr is None else lr
        c1, c2 = 1 - self.b1 ** self.t, 1 - self.b2 ** self.t
        for p, g, m, v in zip(self.params, grads, self.m, self.v):
            m *= self.b1
            m += (1 - self.b1) * g
            v *= self.b2
            v += (1 - self.b2) * g * g
            p -= (lr * (m / c1) / (np.sqrt(v / c2) + self.eps)).astype(p.dtype)
            if weight_decay:
                p -= (lr * weight_decay * p).astype(p.dtype)


def train_mse(net: MLP, x_epochs, y: np.ndarray, weights: np.ndarray, epochs: int, rng: np.random.Generator,
              batch: int = 512, lr: float = 2e-3, weight_decay: float = 1e-4, log=print) -> list[float]:
    """Minimise ``mean(weights · (net(x) − y)²)`` with Adam and a cosine learning-rate decay.

    ``x_epochs(epoch) -> [N, D]`` gives each epoch's (augmented) inputs; ``y [N, D_out]``,
    ``weights [D_out]``. Returns the loss per epoch.
    """
    params = net.W + net.b
    opt = Adam(params, lr)
    n = y.shape[0]
    w = weights.astype(np.float32)[None]
    losses = []
    steps_per_epoch = max(1, n // batch)
    total = epochs * steps_per_epoch
    for ep in range(epochs):
        x = x_epochs(ep)
        order = rng.permutation(n)
        run = 0.0
        for k in range(steps_per_epoch):
            idx = order[k * batch:(k + 1) * batch]
            out, acts = net.forward(x[idx], keep=True)
            diff = out - y[idx]
            run += float(np.mean(w * diff * diff))
            grad = (2.0 / idx.size) * w * diff / y.shape[1]
            gW, gb = net.backward(acts, grad)
            t = (ep * steps_per_epoch + k) / total
            opt.step(gW + gb, lr=lr * 0.5 * (1 + np.cos(np.pi * t)), weight_decay=weight_decay)
        losses.append(run / steps_per_epoch)
        if log and (ep % 5 == 0 or ep == epochs - 1):
            log(f"  epoch {ep + 1:3d}/{epochs}  loss {losses[-1]:.5f}")
    return losses


def train_log_variance(h: np.ndarray, r2: np.ndarray, epochs: int, rng: np.random.Generator, batch: int = 1024,
                       lr: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """A linear head ``log_var = h W + b`` fitted by Gaussian negative log-likelihood of residuals.

    ``h [N, H]`` hidden activations (fixed), ``r2 [N, K]`` squared residuals (rad²).
    Minimises ``mean(log_var + r2 · exp(−log_var))``. Returns ``(W [H, K], b [K])``.
    """
    W = np.zeros((h.shape[1], r2.shape[1]), np.float32)
    b = np.log(np.maximum(r2.mean(0), 1e-8)).astype(np.float32)
    opt = Adam([W, b], lr)
    n = h.shape[0]
    for _ in range(epochs):
        order = rng.permutation(n)
        for k in range(max(1, n // batch)):
            idx = order[k * batch:(k + 1) * batch]
            lv = h[idx] @ W + b
            g = (1.0 - r2[idx] * np.exp(-lv)) / (idx.size * r2.shape[1])
            opt.step([h[idx].T @ g, g.sum(0)])
    return W, b
