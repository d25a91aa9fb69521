"""Structured controllers: fixed entries with ``hj.Structure`` (NaN = free, a number = fixed).

1. A decentralized static gain for COMPleib's REA2 (2 controls, 2 measurements):
   ``Dk = [[k1, 0], [0, k2]]``, each control fed only by its own measurement.
2. A PI controller for COMPleib's HE1 helicopter (2 controls, 1 measurement)
   as an order-1 controller with its pole fixed at the origin::

       dxk/dt = 0 * xk + 1 * y        (Ak = 0 and Bk = 1 fixed: an integrator)
            u = Ki * xk + Kp * y      (Ck = Ki and Dk = Kp free, 2x1 each)

   i.e. ``K(s) = Kp + Ki / s``.

The fixed entries come back exactly as given, and every reported norm is
rechecked with ``hj.hinfnorm`` on the closed loop.
"""

import numpy as np

import hifoojax as hj

nan = np.nan


def check(plant, res, structure):
    """Print the controller, assert the fixed entries are unchanged and the norm re-verifies."""
    K = res.controller.arrays()
    for name, pattern in structure.patterns.items():
        if pattern is None:
            continue
        fixed = ~np.isnan(pattern)
        assert np.array_equal(K[name][fixed], pattern[fixed]), f"{name}: a fixed entry moved"
        print(f"  {name} = {np.array2string(K[name], precision=6)}   (fixed entries: {int(fixed.sum())}, unchanged)")
    gamma, omega = hj.hinfnorm(*hj.closed_loop(plant, res.controller))
    assert abs(float(gamma) - res.value) <= 1e-6 * res.value, "the re-computed norm differs from the result"
    print(f"  closed-loop H-infinity norm {float(gamma):.6f} (re-verified with hj.hinfnorm, peak at {float(omega):.4g} rad/s)")


# --- 1. decentralized static gain --------------------------------------------------------
rea2 = hj.compleib("REA2")
diag = hj.Structure(Dk=[[nan, 0.0], [0.0, nan]])
dec = hj.hifoo(rea2, order=0, structure=diag, nrand=4, seed=0)
print(f"REA2 decentralized static gain: {dec!r}")
check(rea2, dec, diag)
print(f"decentralized static gain (REA2): {dec.value:.6f}")

# --- 2. PI controller with the integrator fixed ------------------------------------------
he1 = hj.compleib("HE1")
pi = hj.Structure(Ak=[[0.0]], Bk=[[1.0]])  # Ck, Dk not given: free
res = hj.hifoo(he1, order=1, structure=pi, nrand=4, seed=0)
print(f"HE1 PI controller: {res!r}")
check(he1, res, pi)
Kp, Ki = res.controller.Dk[:, 0], res.controller.Ck[:, 0]
print(f"  K(s) = Kp + Ki / s with Kp = {np.array2string(Kp, precision=6)}, Ki = {np.array2string(Ki, precision=6)}")
bound = hj.full_order_hinf(he1).gamma
print(f"PI controller (HE1): {res.value:.6f}   (full-order optimum {bound:.6f}: no controller of any order does better)")
assert res.value >= bound * (1 - 1e-6)
print("structured controllers: OK")
