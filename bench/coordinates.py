"""Which coordinates suit stage 2: the controller's own entries or plant-scaled ones?

Stabilizes ``nstart`` plant-scaled starts (stage 1, as ``hj.hifoo`` draws its
"scaled" starts), then runs stage 2 from the same stable points twice: with
``scale = 1`` (HIFOO's BFGS in the controller entries) and with
``scale = variable_scale`` (plant-scaled).  Prints the final norms, the
evaluations and the wall time of each.

    python bench/coordinates.py AC10 0 --starts 6 --time-limit 400
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import hifoojax as hj
from hifoojax.nonsmooth import minimize
from hifoojax.synthesis.objectives import make_abscissa_objective, make_hinf_objective, variable_scale


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plant")
    ap.add_argument("order", type=int)
    ap.add_argument("--starts", type=int, default=6)
    ap.add_argument("--time-limit", type=float, default=400.0, help="seconds per stage-2 run")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    P = hj.load_plant(a.plant)
    par = hj.Parameterization(a.order, P.nu, P.ny)
    plant_scale, unit = variable_scale(P, par), np.ones(par.nvar)
    X0 = 0.1 * np.asarray(jax.random.normal(jax.random.PRNGKey(a.seed), (a.starts, par.nvar))) * plant_scale
    common = dict(normtol=1e-3, evaldist=1e-3, maxit=1000, gs_maxit=100, lane_batch=1)
    t = time.perf_counter()
    r1 = minimize(make_abscissa_objective(P, par), X0, scale=plant_scale, fvalquit=-1e-6, **common)
    print(f"stage 1 (plant-scaled): abscissa {np.round(r1.f, 4)}  {time.perf_counter() - t:.1f} s", flush=True)
    stable = r1.x[np.isfinite(r1.f) & (r1.f < 0)]
    if not len(stable):
        raise SystemExit("no start was stabilized")
    for label, S in (("own entries", unit), ("plant-scaled", plant_scale)):
        t = time.perf_counter()
        r2 = minimize(make_hinf_objective(P, par), stable, scale=S, time_limit=a.time_limit, **common)
        print(f"stage 2 in {label:12s}: {np.round(r2.f, 5)}  evaluations {r2.evaluations}  "
              f"{time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()
