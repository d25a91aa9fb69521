"""Quickstart: a static H-infinity controller for COMPleib's AC8, checked independently."""

import hifoojax as hj

P = hj.compleib("AC8")
print(P, "open-loop spectral abscissa:", float(hj.spectral_abscissa(P.A)))
res = hj.hifoo(P, order=0, nrand=10, seed=0)
print(res)
print(res.controller)
gamma, omega = hj.hinfnorm(*hj.closed_loop(P, res.controller))
print(f"closed-loop H-infinity norm {float(gamma):.6f} at {float(omega):.4g} rad/s (HIFOO, ACC 2008: 2.005)")
print("full-order optimum:", hj.full_order_hinf(P).gamma)
