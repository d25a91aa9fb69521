"""Hamiltonian eigenvalue problems per H-infinity evaluation along BFGS runs (a count, not a time).

One level test (a ``2n x 2n`` Hamiltonian eigenvalue problem) costs most of a
large system's evaluation (BDT2's 82-state loop: 14 of 25 ms; CM4's 240: about
100 of 200 ms), and an evaluation needs one more whenever the seed of the level
iteration (screened candidates, polished) misses the global peak.  For each
plant this runs stage 2's objective from two stabilizing static gains (``maxit``
BFGS iterations, no gradient sampling, one thread) and prints the evaluations,
the level tests and their histogram.  The count is deterministic: compare it
across commits instead of timings on a noisy machine.

    python bench/level_iterations.py [PLANT[:MAXIT] ...]     (default BDT2:40 AC10:40 HF1:40 CM4:10)
"""

from __future__ import annotations

import sys

import jax
import numpy as np

import hifoojax as hj
from hifoojax.nonsmooth import minimize
from hifoojax.objectives import hinf as _hinf
from hifoojax.synthesis.objectives import make_hinf_objective, norm_scale

from hinfnorm import _stabilizing_gain

_COUNTS: list[int] = []


def _counting(level_set):
    def counted(A, B, C, D, omega0, rtol):
        out = level_set(A, B, C, D, omega0, rtol)
        jax.debug.callback(lambda it: _COUNTS.append(int(it)), out[3])
        return out

    return counted


def main(argv):
    _hinf._level_set = _counting(_hinf._level_set)  # (before any program is traced)
    specs = argv or ["BDT2:40", "AC10:40", "HF1:40", "CM4:10"]
    print(f"{'plant':6s} {'n':>4s} {'maxit':>5s} {'evals':>6s} {'tests':>6s} {'per eval':>8s}  histogram (1, 2, 3, ...)")
    for spec in specs:
        name, _, maxit = spec.partition(":")
        P = hj.compleib(name)
        par, x = _stabilizing_gain(P)
        obj = make_hinf_objective(P, par)
        _COUNTS.clear()
        r = minimize(obj.fun, np.stack([x, 1.01 * x]), args=obj.args, scale=norm_scale(P, par),
                     maxit=int(maxit or 40), gradient_sampling=False, lane_batch=1, workers=1, normtol=1e-3,
                     evaldist=1e-3)
        c = np.array(_COUNTS)
        print(f"{name:6s} {P.nx:4d} {int(maxit or 40):5d} {int(r.evaluations.sum()):6d} {int(c.sum()):6d} "
              f"{c.sum() / max(c.size, 1):8.2f}  {np.bincount(c)[1:].tolist()}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
