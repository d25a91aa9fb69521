"""Benchmark of hifoojax.nonsmooth.minimize: batch 1 vs batch 32, GS from all vs best.

Run:  python bench/optim.py
Prints, per test problem, total function+gradient evaluations, warm (compiled)
wall time, and per-start cost for a batch of 1 and of 32 starts; then the
gradient-sampling start policy comparison and the JAX min-norm QP accuracy
against Clarabel.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import hifoojax  # noqa: F401  (x64)
from hifoojax.nonsmooth import minimize, min_norm_in_hull


def rosen(x):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)


def cheb_rosen(x):
    return (x[0] - 1.0) ** 2 / 4.0 + jnp.sum(jnp.abs(x[1:] - 2.0 * x[:-1] ** 2 + 1.0))


_rng = np.random.default_rng(0)
_A, _b = jnp.asarray(_rng.standard_normal((30, 6))), jnp.asarray(_rng.standard_normal(30))
_M = [(_m + _m.T) / 2 for _m in _rng.standard_normal((5, 6, 6))]
_A0, _Ai = jnp.asarray(_M[0]), jnp.asarray(np.stack(_M[1:]))


def max_affine(x):
    return jnp.max(_A @ x + _b)


def max_eig(x):
    return jnp.linalg.eigvalsh(_A0 + jnp.tensordot(x, _Ai, axes=1))[-1]


PROBLEMS = [
    ("rosenbrock n=10", rosen, 10, {}),
    ("cheb-rosen n=2", cheb_rosen, 2, {}),
    ("cheb-rosen n=5", cheb_rosen, 5, {}),
    ("max-affine n=6", max_affine, 6, {}),
    ("max-eig n=4", max_eig, 4, {}),
]


def timed(fun, x0, **opts):
    """Result and best-of-3 warm wall time (the first call compiles)."""
    minimize(fun, x0, **opts)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        r = minimize(fun, x0, **opts)
        best = min(best, time.perf_counter() - t)
    return r, best


def main():
    print(f"jax {jax.__version__}, devices {jax.devices()}")
    print(f"{'problem':18s} {'B':>3s} {'evals':>9s} {'wall s':>8s} {'s/start':>9s} {'evals/start':>11s} {'best f':>12s}")
    for name, fun, n, opts in PROBLEMS:
        x0 = np.random.default_rng(1).uniform(-1, 1, (32, n))
        per = {}
        for B in (1, 32):
            r, dt = timed(fun, x0[:B], **opts)
            ev = int(r.evaluations.sum())
            per[B] = dt / B
            print(f"{name:18s} {B:3d} {ev:9d} {dt:8.3f} {dt / B:9.4f} {ev / B:11.0f} {r.f[r.best]:12.4e}")
        print(f"{'':18s}     per-start speed-up from batching: {per[1] / per[32]:.1f}x")

    print("\nGradient sampling from every uncertified start ('all') vs only the best ('best'), 32 starts:")
    for name, fun, n, opts in PROBLEMS[2:]:
        x0 = np.random.default_rng(1).uniform(-1, 1, (32, n))
        for mode in ("all", "best"):
            r, dt = timed(fun, x0, gs_start=mode, **opts)
            print(f"  {name:18s} {mode:5s} best f {r.f[r.best]:.6e}  median f {np.median(r.f):.3e}  "
                  f"dnorm(best) {r.dnorm[r.best]:.1e}  wall {dt:.3f} s  evals {int(r.evaluations.sum())}")

    print("\nMin-norm QP (Wolfe MNP in JAX) vs Clarabel on random instances:")
    rng = np.random.default_rng(2)
    worst, cnt = 0.0, 0
    for n, N in [(3, 6), (10, 20), (30, 40), (60, 60)]:
        for shift in (0.0, 1.0, 3.0):
            G = rng.standard_normal((n, N)) + shift
            dj = float(np.linalg.norm(np.asarray(min_norm_in_hull(G).d)))
            dc = float(np.linalg.norm(min_norm_in_hull(G, method="clarabel").d))
            worst = max(worst, dj - dc)
            cnt += 1
    print(f"  {cnt} instances: max (||d_jax|| - ||d_clarabel||) = {worst:.2e} (negative: JAX is smaller)")


if __name__ == "__main__":
    main()
