"""Starts in groups on threads (minimize's ``workers``): wall time of stage 2 with 1 and with 2 threads.

For each plant: stage 1 (batched abscissa minimization) from 8 norm-scaled starts, then BFGS on
the H-infinity norm from the stable ones (no gradient sampling), once compiled, with ``workers=1``
and ``workers=2``; prints both times, their ratio, and whether the results are bitwise equal.

    python bench/lane_groups.py              # AC8 (all iterations) and BDT2 (60 iterations per start)
    python bench/lane_groups.py HE1:1000
"""

from __future__ import annotations

import sys
import time

import numpy as np

import hifoojax as hj
from hifoojax.nonsmooth import minimize
from hifoojax.synthesis.objectives import make_abscissa_objective, make_hinf_objective, norm_scale


def stage2_times(name: str, maxit: int, starts: int = 8, seed: int = 0):
    P = hj.compleib(name)
    par = hj.Parameterization(0, P.nu, P.ny)
    S = norm_scale(P, par)
    X0 = 0.1 * np.random.default_rng(seed).standard_normal((starts, par.nvar)) * S
    a = make_abscissa_objective(P, par)
    r1 = minimize(a.fun, X0, args=a.args, scale=S, fvalquit=-1e-6, normtol=1e-3, evaldist=1e-3, lane_batch=1)
    Xs = r1.x[r1.f < 0]
    h = make_hinf_objective(P, par)
    kw = dict(args=h.args, scale=S, normtol=1e-3, evaldist=1e-3, lane_batch=1, gradient_sampling=False, maxit=maxit)
    out = {}
    for w in (1, 2):
        minimize(h.fun, Xs, workers=w, **kw)  # compile
        t = time.perf_counter()
        out[w] = minimize(h.fun, Xs, workers=w, **kw)
        out[f"t{w}"] = time.perf_counter() - t
    same = all(np.array_equal(getattr(out[1], f), getattr(out[2], f)) for f in ("x", "f", "evaluations"))
    return len(Xs), int(out[1].evaluations.sum()), out["t1"], out["t2"], same


def main(argv):
    jobs = argv or ["AC8:1000", "BDT2:60"]
    print(f"{'plant':6} {'starts':>6} {'evals':>7} {'1 thread':>9} {'2 threads':>10} {'ratio':>6}  bitwise equal")
    for job in jobs:
        name, _, maxit = job.partition(":")
        k, ev, t1, t2, same = stage2_times(name, int(maxit or 1000))
        print(f"{name:6} {k:6d} {ev:7d} {t1:8.2f}s {t2:9.2f}s {t1 / t2:6.2f}  {same}")


if __name__ == "__main__":
    main(sys.argv[1:])
