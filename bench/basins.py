"""Many spread-out starts on one row: which local minima does stage 2 end in?

Evidence for rows where hifoojax stays above a published value (AC10 order 0:
13.2365 against HIFOO's 12.83). Runs ``hj.hifoo`` with ``nrand`` starts, all
drawn in plant-scaled coordinates (alternately the gain- and norm-based ones)
with log-spaced sizes from ``--size-lo`` to ``--size-hi`` (scaled units), and
prints how many starts were stabilized and a table of the distinct stage-2 end
values (rounded to 4 significant digits), with the best verified value.

    python bench/basins.py AC10 0 --nrand 120 --time-limit 1500
"""

from __future__ import annotations

import argparse
import collections
import math
import time

import numpy as np

import hifoojax as hj


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("plant")
    ap.add_argument("order", type=int)
    ap.add_argument("--nrand", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size-lo", type=float, default=0.01)
    ap.add_argument("--size-hi", type=float, default=10.0)
    ap.add_argument("--time-limit", type=float, default=None)
    a = ap.parse_args()
    opts = {"scaled_fraction": 1.0, "scaled_start_size": (a.size_lo, a.size_hi), "gs_start": "best"}
    t = time.perf_counter()
    res = hj.hifoo(a.plant, a.order, nrand=a.nrand, seed=a.seed, time_limit=a.time_limit, options=opts)
    wall = time.perf_counter() - t
    ends = [s.value for s in res.starts if math.isfinite(s.value)]
    print(f"{a.plant} order {a.order}: {a.nrand} starts (sizes {a.size_lo:g}-{a.size_hi:g}, seed {a.seed}), "
          f"{len(ends)} stabilized, status {res.status.value}, {wall:.0f} s "
          f"(stage 1 {res.timings.get('stage1', 0):.0f} s, stage 2 {res.timings.get('stage2', 0):.0f} s)")
    print(f"best verified value {res.value:.6f} (certified {res.value_certified})")
    counts = collections.Counter(float(f"{v:.4g}") for v in ends)
    kinds = collections.defaultdict(collections.Counter)
    for s in res.starts:
        if math.isfinite(s.value):
            kinds[float(f"{s.value:.4g}")][s.kind] += 1
    print(f"{'stage-2 end value':>18} {'starts':>6}  kinds")
    for v in sorted(counts):
        print(f"{v:18.4g} {counts[v]:6d}  {dict(kinds[v])}")
    if ends:
        print(f"lowest stage-2 end value {min(ends):.6f}; quantiles 10/50/90 %: "
              + " ".join(f"{q:.4g}" for q in np.quantile(ends, [0.1, 0.5, 0.9])))


if __name__ == "__main__":
    main()
