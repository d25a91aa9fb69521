"""H-infinity norm speed: hifoojax value+gradient vs SLICOT AB13DD (value only).

For closed loops of sizes 4 (HE1), 20 (a random order-0 loop of a 20-state
plant), 82 (BDT2) and 240 (CM4) with a stabilizing static gain, prints the warm
time of one jitted value+gradient evaluation, one AB13DD call, their ratio,
and the throughput of a vmapped batch of 16 controllers against 16 sequential
AB13DD calls.  "hj in-loop" is the same value+gradient inside one compiled
``fori_loop`` over 16 nearby controllers, as the optimizer runs its evaluations
(BFGS and its line search are compiled loops): a separate jitted call pays a
fixed cost per program execution on top (about 0.25 ms at n = 4 and 0.5 ms at
n = 20 here).

    python bench/hinfnorm.py
"""

from __future__ import annotations

import time

import jax
import numpy as np

import hifoojax as hj


def _ab13dd(A, B, C, D):
    import slycot

    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    return slycot.ab13dd("C", "I", "N", "D", n, m, p, A, np.eye(n), B, C, D, 1e-10)[0]


def _stabilizing_gain(P, seed=0):
    """A stabilizing static gain from hifoojax's own stage 1 (batched abscissa minimization)."""
    from hifoojax.nonsmooth import minimize
    from hifoojax.synthesis.objectives import make_abscissa_objective, norm_scale

    par = hj.Parameterization(0, P.nu, P.ny)
    scale = norm_scale(P, par)  # (the systems of the earlier records: variable_scale changed in f61093e)
    X0 = 0.1 * np.random.default_rng(seed).standard_normal((4, par.nvar)) * scale
    r = minimize(make_abscissa_objective(P, par), X0, scale=scale, fvalquit=-1e-3, normtol=1e-3, evaldist=1e-3,
                 lane_batch=1)
    i = int(np.argmin(r.f))
    if not r.f[i] < 0:
        raise RuntimeError(f"could not stabilize {P.name}")
    return par, r.x[i]


def _random_plant(n, seed=0):
    r = np.random.default_rng(seed)
    A = r.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)
    return hj.Plant(A, r.standard_normal((n, 2)), r.standard_normal((n, 2)), r.standard_normal((2, n)),
                    r.standard_normal((2, n)), D12=np.eye(2), D21=np.eye(2), name=f"random{n}")


def _summed(value_and_grad):
    v, g = value_and_grad
    return v + 1e-30 * g.sum()  # (the gradient is computed and kept: it reaches the output)


def timeit(f, reps):
    f()
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps


def main():
    print(f"{'system':8s} {'n':>4s} {'hj val+grad':>12s} {'hj in-loop':>11s} {'AB13DD':>10s} {'ratio':>7s} "
          f"{'in-loop':>8s} {'hj batch16/s':>13s} {'AB13DD 16/s':>12s}")
    for label, P in [("HE1", hj.compleib("HE1")), ("rand20", _random_plant(20)), ("BDT2", hj.compleib("BDT2")),
                     ("CM4", hj.compleib("CM4"))]:
        par, x = _stabilizing_gain(P)
        f = lambda x: hj.hinf_info(*hj.closed_loop(P, par.to_controller(x))).gamma  # noqa: E731
        vg = jax.jit(jax.value_and_grad(f))
        reps = 20 if P.nx < 100 else 5
        t_hj = timeit(lambda: jax.block_until_ready(vg(x)), reps)
        Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(P, par.to_controller(x)))
        t_ab = timeit(lambda: _ab13dd(Acl, Bcl, Ccl, Dcl), reps)
        X = x + 1e-4 * np.random.default_rng(1).standard_normal((16, par.nvar))
        in_loop = jax.jit(lambda X: jax.lax.fori_loop(0, X.shape[0], lambda i, acc: acc + _summed(vg(X[i])), 0.0))
        t_loop = timeit(lambda: jax.block_until_ready(in_loop(X)), max(reps // 4, 2)) / X.shape[0]
        vgb = jax.jit(jax.vmap(jax.value_and_grad(f)))
        t_b = timeit(lambda: jax.block_until_ready(vgb(X)), max(reps // 4, 2))
        loops = [tuple(np.asarray(M) for M in hj.closed_loop(P, par.to_controller(xi))) for xi in X]
        t_s = timeit(lambda: [_ab13dd(*c) for c in loops], max(reps // 4, 2))
        print(f"{label:8s} {Acl.shape[0]:4d} {t_hj * 1e3:10.2f}ms {t_loop * 1e3:9.2f}ms {t_ab * 1e3:8.2f}ms "
              f"{t_hj / t_ab:7.2f} {t_loop / t_ab:8.2f} {16 / t_b:13.1f} {16 / t_s:12.1f}", flush=True)


if __name__ == "__main__":
    main()
