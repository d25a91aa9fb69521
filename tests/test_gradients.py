"""Gradients of the closed-loop objectives against central finite differences (HE1, AC8, REA2; orders 0, 2)."""

import jax
import numpy as np
import pytest

import hifoojax as hj
from hifoojax.nonsmooth import minimize
from hifoojax.synthesis.objectives import make_abscissa_objective, variable_scale


def _generic_stabilizing_point(P, order, seed):
    """A stabilizing controller from a stage-1 run, moved off any tie by a small random step."""
    par = hj.Parameterization(order, P.nu, P.ny)
    scale = variable_scale(P, par)
    alpha = make_abscissa_objective(P, par)
    rng = np.random.default_rng(seed)
    r = minimize(alpha, 0.1 * rng.standard_normal((3, par.nvar)) * scale, scale=scale, fvalquit=-0.05, normtol=1e-3,
                 evaldist=1e-3, lane_batch=1)
    i = int(np.argmin(r.f))
    assert r.f[i] < 0, f"{P.name} order {order}: no stabilizing start"
    x = r.x[i]
    return par, x * (1 + 1e-3 * rng.standard_normal(x.shape))


def _central_differences(f, x, h):
    return np.array([(float(f(x + h * e)) - float(f(x - h * e))) / (2 * h) for e in np.eye(x.size)])


@pytest.mark.parametrize("name", ["HE1", "AC8", "REA2"])
@pytest.mark.parametrize("order", [0, 2])
def test_objective_gradients_match_finite_differences(name, order):
    P = hj.compleib(name)
    par, x = _generic_stabilizing_point(P, order, seed=order)
    hinf = jax.jit(lambda x: hj.hinfnorm(*hj.closed_loop(P, par.to_controller(x)))[0])
    absc = jax.jit(lambda x: hj.spectral_abscissa(hj.closed_loop(P, par.to_controller(x))[0]))
    assert np.isfinite(float(hinf(x))) and float(absc(x)) < 0
    for f in (hinf, absc):
        g = np.asarray(jax.grad(f)(x))
        h = 1e-6
        fd = _central_differences(f, x, h)
        err = np.linalg.norm(g - fd) / np.linalg.norm(fd)
        assert err <= 1e-5, (name, order, f, err)
