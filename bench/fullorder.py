"""Table I full-order column from hifoojax: gamma, achieved norm of the formed controller, wall time.

    python bench/fullorder.py [NAME ...]

``gamma`` is the optimum (the regularized limit, or the exact singular limit marked ``exact`` where
the singular side is invertible and minimum phase), ``achieved`` the hinfnorm of the returned full-order
controller on the original plant (an upper bound), ``lower`` the certificate: the bisection bracket for
regular plants, the larger one-sided (full-information / full-control) optimum for singular ones.
"""

import sys
import time

import numpy as np

import hifoojax as hj
from hifoojax.synthesis.fullorder import full_order_hinf

KNOWN = {  # SB10AD / issue #4 / paper (Table I) values
    "AC8": ("1.6165 (SB10AD)", 1.6165),
    "ENNS": ("1.12669 (SB10AD)", 1.12669),
    "HE1": ("0.0736 (paper 0.0737)", 0.0736),
    "REA2": ("1.134 (paper 1.135)", 1.134),
    "AC10": ("~2.94 (paper 3.23)", 2.94),
    "BDT2": ("paper 0.234", 0.234),
    "HF1": ("0.44721", 0.44721),
    "CM4": ("0.81650", 0.81650),
}


def main(names):
    print(f"{'plant':6s} {'nx':>4s} {'gamma':>10s} {'achieved':>10s} {'lower':>10s} {'time s':>7s}  known / paper       eps history")
    for name in names:
        plant = hj.enns() if name == "ENNS" else hj.compleib(name)
        t0 = time.perf_counter()
        try:
            r = full_order_hinf(plant)
        except hj.HifooError as exc:
            print(f"{name:6s} failed: {exc}")
            continue
        dt = time.perf_counter() - t0
        hist = r.info.get("regularization", {}).get("history", [])
        eh = ", ".join(f"{h['eps']:.0e}:{h['gamma']:.5g}" for h in hist if h.get("gamma") is not None and h["eps"] > 0)
        if "singular_limit" in r.info:
            eh = f"exact {r.info['singular_limit']['side']} side (regularized {r.info['singular_limit']['regularized_gamma']:.6g}); " + eh
        label, val = KNOWN.get(name, ("", np.nan))
        rel = (r.gamma - val) / val
        print(
            f"{name:6s} {plant.nx:4d} {r.gamma:10.6g} {r.achieved:10.6g} {r.lower_bound:10.6g} {dt:7.1f}  "
            f"{label:18s} rel {rel:+.1e}  {eh}",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:] or ["AC8", "ENNS", "HE1", "REA2", "AC10", "BDT2", "HF1", "CM4"])
