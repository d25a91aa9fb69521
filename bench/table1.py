"""Table I of Gumussoy & Overton (ACC 2008) reproduced by hifoojax, plus Enns' order sweep.

Prints, per row: plant, order, full-order optimum (hifoojax), published HIFOO value,
hifoojax value (verified), relative gap to the published value, wall time of the
first call (compilation included) and of a second, warm call, and evaluations.

    python bench/table1.py                # the whole table (large plants included)
    python bench/table1.py AC8 HE1        # selected plants
    python bench/table1.py --enns         # Enns' order sweep 7..1 as well
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hifoojax as hj

ROWS = [  # plant, order, published HIFOO value
    ("AC8", 0, 2.005), ("HE1", 0, 0.154), ("REA2", 0, 1.149), ("AC10", 0, 12.83), ("AC10", 1, 10.338),
    ("BDT2", 0, 0.6515), ("HF1", 0, 0.447), ("CM4", 0, 0.816),
]
ENNS_PUBLISHED = {7: 1.1655, 6: 1.1447, 5: 1.1508, 4: 1.1923, 3: 1.1921, 2: 1.2438, 1: 1.4256}


def run_row(name, order, published, nrand, seed, time_limit, full=True):
    P = hj.load_plant(name)
    t = time.perf_counter()
    fo = hj.full_order_hinf(P).gamma if full else float("nan")
    t_full = time.perf_counter() - t
    t = time.perf_counter()
    res = hj.hifoo(P, order, nrand=nrand, seed=seed, time_limit=time_limit)
    t_cold = time.perf_counter() - t
    t = time.perf_counter()
    hj.hifoo(P, order, nrand=nrand, seed=seed, time_limit=time_limit)
    t_warm = time.perf_counter() - t
    evals = sum(s.evaluations for s in res.starts)
    gap = res.value / published - 1
    print(f"{name:5s} {order:2d} {fo:10.5f} {published:9.4f} {res.value:11.6f} {gap:+9.2e} "
          f"{t_cold:8.1f} {t_warm:8.1f} {evals:8d} {t_full:7.1f}  {res.status.value}", flush=True)
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plants", nargs="*", help="subset of plants (default: all rows)")
    ap.add_argument("--nrand", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--enns", action="store_true", help="also run Enns' order sweep")
    ap.add_argument("--no-full", action="store_true", help="skip the full-order column")
    a = ap.parse_args()
    print("plant ord  full-order  published    hifoojax       gap   cold s   warm s    evals  full s  status")
    for name, order, pub in ROWS:
        if a.plants and name not in a.plants:
            continue
        run_row(name, order, pub, a.nrand, a.seed, a.time_limit, full=not a.no_full)
    if a.enns:
        t = time.perf_counter()
        rs = hj.hifoo_orders("ENNS", [1, 2, 3, 4, 5, 6, 7], nrand=a.nrand, seed=a.seed)
        print(f"\nENNS order sweep (warm-started, {time.perf_counter() - t:.1f} s in all; full order 1.12669)")
        for r in rs:
            print(f"  order {r.order}: hifoojax {r.value:.6f}   published {ENNS_PUBLISHED[r.order]:.4f}   "
                  f"gap {r.value / ENNS_PUBLISHED[r.order] - 1:+.2e}")


if __name__ == "__main__":
    main()
