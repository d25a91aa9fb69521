"""Command line: ``hifoojax list | solve | orders | fullorder``.

Exit codes: 0 success; 1 nothing could be stabilized; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _parse_orders(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def _summary(res) -> str:
    lines = [repr(res), f"  H-infinity norm (verified): {res.value:.8g}",
             f"  spectral abscissa: {res.spectral_abscissa:.6g} 1/s   peak frequency: {res.peak_frequency:.6g} rad/s",
             f"  certificate: dnorm={res.certificate['dnorm']:.3g} evaldist={res.certificate['evaldist']:.3g}",
             str(res.controller)]
    return "\n".join(lines)


def main(argv=None) -> int:
    import hifoojax as hj

    ap = argparse.ArgumentParser(prog="hifoojax", description="Fixed-order H-infinity controller design (HIFOO in JAX)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="bundled plants and their sizes")
    s = sub.add_parser("solve", help="design a controller of one order")
    s.add_argument("plant", help="bundled name (AC8, ENNS, ...) or a .npz/.mat file")
    s.add_argument("--order", type=int, default=0)
    s.add_argument("--restarts", type=int, default=10)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--time-limit", type=float, default=None)
    s.add_argument("--json", help="write the full result as JSON to this file")
    o = sub.add_parser("orders", help="order continuation table")
    o.add_argument("plant")
    o.add_argument("--orders", default="0-2", help="e.g. 0-4 or 1,3")
    o.add_argument("--restarts", type=int, default=10)
    o.add_argument("--seed", type=int, default=0)
    f = sub.add_parser("fullorder", help="full-order H-infinity optimum")
    f.add_argument("plant")
    a = ap.parse_args(argv)
    try:
        if a.cmd == "list":
            for name, d in hj.plant_sizes().items():
                print(f"{name:8s} nx={d['nx']:4d} nw={d['nw']:3d} nu={d['nu']:3d} nz={d['nz']:3d} ny={d['ny']:3d}")
            return 0
        if a.cmd == "solve":
            print(f"hifoojax: {a.plant} order {a.order}, {a.restarts} starts ...", file=sys.stderr)
            res = hj.hifoo(a.plant, a.order, nrand=a.restarts, seed=a.seed, time_limit=a.time_limit)
            print(_summary(res))
            if a.json:
                with open(a.json, "w") as fh:
                    fh.write(res.to_json(indent=1))
            if res.status is hj.HifooStatus.NOT_STABILIZED:
                print(f"hifoojax: no start could be stabilized (best abscissa {res.spectral_abscissa:.4g})",
                      file=sys.stderr)
                return 1
            return 0
        if a.cmd == "orders":
            rs = hj.hifoo_orders(a.plant, _parse_orders(a.orders), nrand=a.restarts, seed=a.seed)
            print("order  H-infinity norm  spectral abscissa  status")
            for r in rs:
                print(f"{r.order:5d}  {r.value:15.8g}  {r.spectral_abscissa:17.6g}  {r.status.value}")
            return 0
        if a.cmd == "fullorder":
            r = hj.full_order_hinf(hj.load_plant(a.plant))
            print(r)
            return 0
    except (ValueError, KeyError, TypeError, OSError) as exc:
        print(f"hifoojax: error: {exc}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
