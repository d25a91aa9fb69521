"""Table I of Gumussoy & Overton (ACC 2008) reproduced by hifoojax, plus Enns' order sweep.

Prints, per row: plant, order, full-order optimum (hifoojax), published HIFOO value,
hifoojax value (verified), relative gap to the published value, the first call's
time split into compilation (or loading from the persistent cache) and run, the
wall and CPU time of a second, warm call, and evaluations.  ``--markdown FILE``
also writes the table as Markdown.

    python bench/table1.py                # the whole table (large plants included)
    python bench/table1.py AC8 HE1        # selected plants
    python bench/table1.py --enns         # Enns' order sweep 7..1 as well
"""

from __future__ import annotations

import argparse
import json
import threading
import time


import hifoojax as hj

ROWS = [  # plant, order, published HIFOO value
    ("AC8", 0, 2.005), ("HE1", 0, 0.154), ("REA2", 0, 1.149), ("AC10", 0, 12.83), ("AC10", 1, 10.338),
    ("BDT2", 0, 0.6515), ("HF1", 0, 0.447), ("CM4", 0, 0.816),
]
ENNS_PUBLISHED = {7: 1.1655, 6: 1.1447, 5: 1.1508, 4: 1.1923, 3: 1.1921, 2: 1.2438, 1: 1.4256}


def run_row(name, order, published, nrand, seed, time_limit, full=True, rerun=True, options=None):
    P = hj.load_plant(name)
    t = time.perf_counter()
    fo = hj.full_order_hinf(P).gamma if full else float("nan")
    t_full = time.perf_counter() - t
    res = hj.hifoo(P, order, nrand=nrand, seed=seed, time_limit=time_limit, options=options)
    # the first call may leave a compilation running on its worker thread (gradient-sampling programs
    # it did not need); the warm call must not wait for it (HE1: 1.8 s instead of 0.1 s)
    for th in threading.enumerate():
        if th.name == "hifoojax-compile":
            th.join()
    t, c = time.perf_counter(), time.process_time()
    warm = hj.hifoo(P, order, nrand=nrand, seed=seed, time_limit=time_limit, options=options) if rerun else res
    t_warm, c_warm = time.perf_counter() - t, time.process_time() - c
    evals = sum(s.evaluations for s in res.starts)
    gap = res.value / published - 1
    row = dict(plant=name, order=order, full=fo, published=published, value=res.value, gap=gap,
               compile=res.timings["compile"], run=res.timings["run"], warm=t_warm if rerun else float("nan"),
               warm_cpu=c_warm if rerun else float("nan"), evals=evals, full_s=t_full, status=res.status.value,
               same=bool(warm.value == res.value))
    print(f"{name:5s} {order:2d} {fo:10.5f} {published:9.4f} {res.value:11.6f} {gap:+9.2e} "
          f"{row['compile']:7.1f} {row['run']:7.1f} {row['warm']:7.1f} {row['warm_cpu']:7.1f} {evals:7d} "
          f"{t_full:6.1f}  {res.status.value}{'' if row['same'] else ' (warm run differs!)'}", flush=True)
    return row


def markdown(rows) -> str:
    """The rows as a Markdown table (values as printed by the benchmark)."""
    out = ["| plant | order | full order | HIFOO (published) | hifoojax | gap | compile s | run s | warm s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['plant']} | {r['order']} | {r['full']:.5f} | {r['published']:.4f} | {r['value']:.6f} | "
                   f"{r['gap']:+.1e} | {r['compile']:.1f} | {r['run']:.1f} | {r['warm']:.1f} |")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plants", nargs="*", help="subset of plants (default: all rows)")
    ap.add_argument("--nrand", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--enns", action="store_true", help="also run Enns' order sweep")
    ap.add_argument("--no-full", action="store_true", help="skip the full-order column")
    ap.add_argument("--no-warm", action="store_true", help="skip the second (warm) call")
    ap.add_argument("--markdown", help="also write the table as Markdown to this file")
    ap.add_argument("--options", type=json.loads, default=None, help="hifoo options as JSON, e.g. '{\"race_after\": 0}'")
    a = ap.parse_args()
    print("plant ord  full-order  published    hifoojax       gap compile     run    warm warmcpu   evals full s  status")
    rows = []
    for name, order, pub in ROWS:
        if a.plants and name not in a.plants:
            continue
        rows.append(run_row(name, order, pub, a.nrand, a.seed, a.time_limit, full=not a.no_full,
                            rerun=not a.no_warm, options=a.options))
    if a.markdown:
        with open(a.markdown, "w") as fh:
            fh.write(markdown(rows))
    if a.enns:
        t = time.perf_counter()
        rs = hj.hifoo_orders("ENNS", [1, 2, 3, 4, 5, 6, 7], nrand=a.nrand, seed=a.seed, options=a.options)
        print(f"\nENNS order sweep (warm-started, {time.perf_counter() - t:.1f} s in all; full order 1.12669)")
        for r in rs:
            print(f"  order {r.order}: hifoojax {r.value:.6f}   published {ENNS_PUBLISHED[r.order]:.4f}   "
                  f"gap {r.value / ENNS_PUBLISHED[r.order] - 1:+.2e}")


if __name__ == "__main__":
    main()
