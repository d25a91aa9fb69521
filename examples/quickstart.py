"""Quickstart: closed-loop H-infinity norm of a bundled COMPleib plant (AC8)."""

import numpy as np

import hifoojax as hj

P = hj.compleib("AC8")
print(P)
# open-loop spectral abscissa: AC8 is unstable without feedback
print("open-loop spectral abscissa:", float(hj.spectral_abscissa(P.A)))
K = hj.Controller.static(np.zeros((P.nu, P.ny)))
gamma, omega = hj.hinfnorm(*hj.closed_loop(P, K))
print("closed-loop H-infinity norm with K = 0:", float(gamma))
