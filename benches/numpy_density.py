"""A vectorised numpy implementation of the thesis' densities — the benchmark baseline, and an
independent reference for the tests (it shares no code with the Rust core).

Normalised Gaussian × antipodal von Mises–Fisher kernel on R³ × S^{D−1}:
``K = (2πσ²)^{-3/2} exp(−d²/2σ²) · C_D(κ)/2 · (e^{κ μ·θ} + e^{−κ μ·θ})`` with
``C_4(κ) = κ / (4π² I₁(κ))`` and ``C_3(κ) = κ / (4π sinh κ)``.
"""
from __future__ import annotations

import numpy as np
from scipy.special import ive


def kappa(sigma_r: float, dim: int) -> float:
    return 1.0 / (1.0 - np.cos(sigma_r / 2 if dim == 4 else sigma_r))


def log_mode_constant(k: float, dim: int) -> float:
    """``ln(C_D(κ) e^κ / 2)``."""
    if dim == 4:
        return np.log(k) - np.log(4 * np.pi**2) - np.log(ive(1, k)) - np.log(2)
    return np.log(k) - np.log(2 * np.pi) - np.log1p(-np.exp(-2 * k)) - np.log(2)


def evaluate(particles: np.ndarray, weights: np.ndarray, sigma_t: float, sigma_r: float, queries: np.ndarray,
             *, normalized: bool = True, chunk: int = 256) -> np.ndarray:
    """Exact kernel sum at each query, vectorised over particles in chunks of queries."""
    dim = particles.shape[1] - 3
    k = kappa(sigma_r, dim)
    w = weights / weights.sum()
    logc = -1.5 * np.log(2 * np.pi * sigma_t**2) + log_mode_constant(k, dim) if normalized else 0.0
    out = np.empty(len(queries))
    p, o = particles[:, :3], particles[:, 3:]
    for s in range(0, len(queries), chunk):
        q = queries[s:s + chunk]
        d2 = ((q[:, None, :3] - p[None, :, :]) ** 2).sum(-1)
        a = np.abs(q[:, 3:] @ o.T)
        val = np.exp(-d2 / (2 * sigma_t**2) - k * (1 - a)) * (1 + np.exp(-2 * k * a))
        out[s:s + chunk] = np.exp(logc) * (val @ w)
    return out


def _wood_w(k: float, dim: int, n: int, rng: np.random.Generator) -> np.ndarray:
    m = dim - 1
    b = m / (2 * k + np.sqrt(4 * k * k + m * m))
    x0 = (1 - b) / (1 + b)
    c = k * x0 + m * np.log(1 - x0 * x0)
    out = np.empty(n)
    todo = np.arange(n)
    while todo.size:
        z = rng.beta(m / 2, m / 2, todo.size)
        w = (1 - (1 + b) * z) / (1 - (1 - b) * z)
        ok = k * w + m * np.log(1 - x0 * w) - c >= np.log(rng.uniform(size=todo.size))
        out[todo[ok]] = w[ok]
        todo = todo[~ok]
    return out


def sample_se3(particles: np.ndarray, weights: np.ndarray, sigma_t: float, sigma_r: float, n: int,
               rng: np.random.Generator) -> np.ndarray:
    """Vectorised sampling of an SE(3) density (Wood's sampler, quaternion product for the mean)."""
    k = kappa(sigma_r, 4)
    idx = rng.choice(len(particles), n, p=weights / weights.sum())
    pos = particles[idx, :3] + sigma_t * rng.standard_normal((n, 3))
    w = _wood_w(k, 4, n, rng)
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    local = np.concatenate([w[:, None], np.sqrt(1 - w * w)[:, None] * v], axis=1)
    mu = particles[idx, 3:]
    aw, ax, ay, az = mu.T
    bw, bx, by, bz = local.T
    q = np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                  aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)
    q *= rng.choice([-1.0, 1.0], n)[:, None]
    return np.concatenate([pos, q], axis=1)
