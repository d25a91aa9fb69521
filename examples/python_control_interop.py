"""python-control interop: build a plant with ``control.ss``, design, simulate, cross-check.

The plant is the classic non-collocated two-mass-spring system: the control
force ``u`` acts on mass 1, the position of mass 2 is measured (with noise
``n``) and must reject a force disturbance ``d`` on mass 2::

    states  x = [x1, x2, v1, v2]          (positions m, velocities m/s)
    inputs  [d, n, u]                     (w = [d, n] exogenous, u = control)
    outputs [z_pos, z_u, y]               (z = [x2, 0.1 u] regulated, y = x2 + 0.1 n)

``hj.Plant.from_statespace(G, nmeas=1, ncon=1)`` takes the last output as the
measurement and the last input as the control (python-control's
``hinfsyn`` convention).  The closed loop is then formed twice: by hifoojax
(``hj.closed_loop``) and independently by python-control (``interconnect``,
wiring signals by name, positive feedback ``u = K y``); both must have the
same H-infinity norm.  Finally the step response from ``d`` to ``x2`` is
simulated with ``control.step_response``.
"""

import numpy as np

import control
import hifoojax as hj

# --- the generalized plant, built with python-control ----------------------------------
k, c = 1.0, 0.02  # spring constant (N/m) and damping (N s/m); unit masses
A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k, k, -c, c], [k, -k, c, -c]], dtype=float)
B = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 1], [1, 0, 0]], dtype=float)  # columns d, n, u
C = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0]], dtype=float)  # rows z_pos, z_u, y
D = np.array([[0, 0, 0], [0, 0, 0.1], [0, 0.1, 0]], dtype=float)
G = control.ss(A, B, C, D, inputs=["d", "n", "u"], outputs=["z_pos", "z_u", "y"], name="G")
plant = hj.Plant.from_statespace(G, nmeas=1, ncon=1, name="two-mass")
print(plant, "open-loop poles:", np.round(np.linalg.eigvals(plant.A), 4))

# --- design an order-2 controller ---------------------------------------------------------
res = hj.hifoo(plant, order=2, nrand=6, seed=0)
print(res)
bound = hj.full_order_hinf(plant).gamma
print(f"full-order optimum (order 4): {bound:.6f}")

# --- closed loop by hifoojax and by python-control -----------------------------------------
Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(plant, res.controller))
gamma_hj, w_hj = (float(v) for v in hj.hinfnorm(Acl, Bcl, Ccl, Dcl))
K = control.ss(*res.controller.arrays().values(), inputs=["y"], outputs=["u"], name="K")  # u = Ck xk + Dk y
T = control.interconnect([G, K], inplist=["d", "n"], outlist=["z_pos", "z_u"], name="T")
assert np.max(np.linalg.eigvals(T.A).real) < 0, "python-control's closed loop is unstable"

omega = np.geomspace(1e-3, 1e3, 4000)
omega = np.sort(np.concatenate([omega, [w_hj] if np.isfinite(w_hj) and w_hj > 0 else []]))
resp = T.frequency_response(omega)
gains = np.linalg.svd(np.moveaxis(resp.complex, -1, 0), compute_uv=False)[:, 0]
gamma_sweep = float(max(gains.max(), np.linalg.norm(T.D, 2)))
try:
    import slycot  # noqa: F401  (python-control's H-infinity norm needs it)

    gamma_pc = float(control.linfnorm(T)[0])  # L-infinity = H-infinity for a stable system
except ImportError:
    gamma_pc = float("nan")

print(f"hj.hinfnorm (hifoojax closed loop):       {gamma_hj:.8f} at {w_hj:.5g} rad/s")
print(f"control.linfnorm (python-control loop):   {gamma_pc:.8f}")
print(f"frequency sweep (python-control loop):    {gamma_sweep:.8f}")
rel = abs(gamma_hj - (gamma_pc if np.isfinite(gamma_pc) else gamma_sweep)) / gamma_hj
print(f"relative difference hifoojax vs python-control: {rel:.2e}")
assert gamma_sweep <= gamma_hj * (1 + 1e-8), "the sweep found a larger gain than the certified norm"
assert rel < 1e-6, "hifoojax and python-control disagree on the closed-loop norm"

# --- step response from the disturbance force d to the position x2 of mass 2 -------------
t = np.linspace(0, 60, 3001)
cl = control.step_response(T, t, input=0, output=0)  # closed loop, d -> z_pos = x2
ol = control.step_response(control.ss(A, B[:, [0]], C[[0]], D[[0], [0]]), t)  # open loop (drifts)
y_cl, y_ol = np.ravel(cl.outputs), np.ravel(ol.outputs)
dc = float(control.dcgain(T)[0, 0])
print(f"step d -> x2: closed-loop peak {np.max(np.abs(y_cl)):.4f} m, value at t=60 s {y_cl[-1]:.4f} m "
      f"(DC gain {dc:.4f}); open loop reaches {y_ol[-1]:.1f} m (rigid-body drift)")
assert abs(y_cl[-1] - dc) < 1e-2 * max(1.0, abs(dc)), "closed-loop step response has not settled to its DC gain"
print("python-control interop: OK")
