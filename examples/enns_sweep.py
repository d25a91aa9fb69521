"""Order sweep on Enns' 8-state plant, against HIFOO's published values.

``hj.hifoo_orders`` starts each order from the previous order's controller
(padded with a decoupled stable state), so the values never increase with
the order.  By default only orders 1-2 with 3 restarts run, to stay under a
minute; ``python examples/enns_sweep.py --orders 1-7 --nrand 10`` gives the
full table.  Nothing is tuned to the published numbers: the comparison is
printed as it comes out.
"""

import argparse

import hifoojax as hj
from hifoojax.cli import parse_orders

# HIFOO's published closed-loop H-infinity norms for ENNS, orders 1..7, and the full-order optimum.
PUBLISHED = {1: 1.4256, 2: 1.2438, 3: 1.1921, 4: 1.1923, 5: 1.1508, 6: 1.1447, 7: 1.1655}
PUBLISHED_FULL_ORDER = 1.1267

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--orders", type=parse_orders, default=[1, 2], help="e.g. 1-7 (default 1-2)")
ap.add_argument("--nrand", type=int, default=3, help="random starts per order (default 3)")
args = ap.parse_args()
if max(args.orders) > 7 or min(args.orders) < 1:
    ap.error("published values exist for orders 1..7")
NRAND = args.nrand

plant = hj.enns()
results = hj.hifoo_orders(plant, args.orders, nrand=NRAND, seed=0)
full = hj.full_order_hinf(plant)

print(f"{plant}: order sweep with nrand={NRAND}, seed=0")
print("order  hifoojax   published  beats published?  time (s)")
for r in results:
    pub = PUBLISHED[r.order]
    verdict = "equal (4 digits)" if round(r.value, 4) == pub else ("yes" if r.value < pub else "no")
    print(f"{r.order:5d}  {r.value:9.6f}  {pub:9.4f}  {verdict:16s}  {r.timings['total']:8.1f}")
print(f"full   {full.gamma:9.6f}  {PUBLISHED_FULL_ORDER:9.4f}  (full-order optimum, order {plant.nx})")
values = [r.value for r in results]
assert all(b <= a * (1 + 1e-9) for a, b in zip(values, values[1:])), "order continuation must be monotone"
assert all(v >= full.gamma * (1 - 1e-6) for v in values), "a fixed-order value below the full-order optimum"
print("ENNS sweep: OK")
