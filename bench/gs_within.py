"""Where stage 2's winners come from: each start's BFGS end value against its value after gradient sampling.

The evidence behind hifoo's ``gs_within`` default (gradient sampling only from the uncertified starts
within that share of the best BFGS end value).  Runs ``hj.hifoo_orders(PLANT, ORDERS, nrand=10,
seed=0)`` with every uncertified start sampled (``gs_within=inf``, the old default) and prints, per
stage-2 call (the polish included), the starts sorted by their BFGS end value: how far above the
best one it was, its value after sampling, and its evaluations.  The lanes do not depend on each
other, so a run with any finite ``gs_within`` gives the same values for the starts it keeps.

    python bench/gs_within.py ENNS 3,4,5        (about 20 minutes on two busy cores)
    python bench/gs_within.py AC10 1
"""

from __future__ import annotations

import sys
import time

import numpy as np

import hifoojax as hj
from hifoojax.synthesis import hifoo as _hifoo

_CALLS: list[dict] = []
_history_entries = _hifoo._history_entries


def _recording(r, rows, kinds):
    out = _history_entries(r, rows, kinds)
    ends = []
    for i in range(len(list(rows))):
        h = r.history[i]
        h = h[np.isfinite(h)]
        ends.append(float(h[-1]) if h.size else float("nan"))  # the last BFGS iterate
    _CALLS.append({"bfgs_end": np.array(ends), "final": np.asarray(r.f, float), "evals": np.asarray(r.evaluations)})
    return out


def main(argv):
    plant, orders = argv[0], [int(o) for o in argv[1].split(",")]
    _hifoo._history_entries = _recording
    t = time.perf_counter()
    results = hj.hifoo_orders(plant, orders, nrand=10, seed=0, options={"gs_within": float("inf")})
    for r in results:
        print(f"{plant} order {r.order}: {r.value:.6f} ({r.status.value})")
    print(f"total {time.perf_counter() - t:.0f} s")
    for c in _CALLS:
        b, f = c["bfgs_end"], c["final"]
        if not (f.size and np.all(f[np.isfinite(f)] >= 0)):
            continue  # stage 1 (spectral abscissas)
        best = np.nanmin(b)
        w = int(np.nanargmin(np.where(np.isfinite(f), f, np.nan)))
        print(f"  call: best {f[w]:.6f} from a start whose BFGS end was {100 * (b[w] / best - 1):+.2f} % above the best "
              f"BFGS end {best:.6f}")
        for i in np.argsort(b):
            print(f"    BFGS end {b[i]:.6f} ({100 * (b[i] / best - 1):+8.2f} %) -> {f[i]:.6f}   evaluations {c['evals'][i]}")


if __name__ == "__main__":
    main(sys.argv[1:])
