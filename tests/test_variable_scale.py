"""The plant-scaled coordinates (``variable_scale``): what they depend on and their size on known plants."""

import numpy as np
import pytest

import hifoojax as hj
from hifoojax.synthesis.objectives import measurement_gains, variable_scale


def _blocks(scale, par):
    """Split a full (unstructured) scale vector into its Ak, Bk, Ck, Dk blocks (column-major)."""
    nk, nu, ny = par.order, par.nu, par.ny
    shapes = [(nk, nk), (nk, ny), (nu, nk), (nu, ny)]
    out, i = [], 0
    for shape in shapes:
        size = shape[0] * shape[1]
        out.append(scale[i:i + size].reshape(shape, order="F"))
        i += size
    return out


def _first_order_plant(k, a):
    """G22 = k / (s + a), a scalar lag; the other channels are arbitrary."""
    return hj.Plant(A=[[-a]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[k]], D11=[[0.0]], D12=[[1.0]], D21=[[1.0]])


@pytest.mark.parametrize("k", [1e-6, 1.0, 3e5])
@pytest.mark.parametrize("a", [1e-3, 2.0, 1e4])
def test_first_order_lag(k, a):
    """For k / (s + a): rate a, and a static gain of size a / k (the gain that moves the pole by about a).

    The measured gain is a quantile of k / |jw + a| over w in (a / 10, 10 a) on a log grid,
    so Dk's scale is a / k within a few percent (1 / 0.988 at the 0.9 quantile)."""
    P = _first_order_plant(k, a)
    par = hj.Parameterization(1, 1, 1)
    Ak, Bk, Ck, Dk = _blocks(variable_scale(P, par), par)
    assert Ak[0, 0] == pytest.approx(a, rel=1e-12)
    assert Dk[0, 0] == pytest.approx(a / k, rel=0.03)
    # the dynamic part Ck Bk / Ak is as large as Dk
    assert Ck[0, 0] * Bk[0, 0] / Ak[0, 0] == pytest.approx(Dk[0, 0], rel=1e-12)


def test_independent_of_the_state_coordinates():
    """Only the measurement transfer and the poles enter: scaling AC10's states by random powers of ten
    (up to 1e3 either way) leaves the scale unchanged, while the norms of the rows of C2 and the columns
    of B2, which the scale was built from before, change by orders of magnitude."""
    P = hj.compleib("AC10")
    rng = np.random.default_rng(0)
    n = P.A.shape[0]
    t = 10.0 ** rng.uniform(-3, 3, n)
    A, B1, B2, C1, C2 = (np.asarray(M) for M in (P.A, P.B1, P.B2, P.C1, P.C2))
    Q = hj.Plant(A=t[:, None] * A / t[None, :], B1=t[:, None] * B1, B2=t[:, None] * B2, C1=C1 / t[None, :],
                 C2=C2 / t[None, :], D11=P.D11, D12=P.D12, D21=P.D21)
    par = hj.Parameterization(1, P.nu, P.ny)
    np.testing.assert_allclose(variable_scale(Q, par), variable_scale(P, par), rtol=1e-6)
    ratio = np.linalg.norm(C2 / t[None, :], axis=1) / np.linalg.norm(C2, axis=1)
    assert np.max(np.abs(np.log10(ratio))) > 1


def test_measurement_units():
    """Measuring every output in units t times smaller (G22 -> t G22) divides the static gains' scale by t
    and the dynamic part's (Ck Bk / Ak) by t as well; the controller's rate is unchanged."""
    P = hj.compleib("AC8")
    par = hj.Parameterization(2, P.nu, P.ny)
    t = 1e4
    Py = hj.Plant(A=P.A, B1=P.B1, B2=P.B2, C1=P.C1, C2=t * np.asarray(P.C2), D11=P.D11, D12=P.D12,
                  D21=t * np.asarray(P.D21))
    base = _blocks(variable_scale(P, par), par)
    Ak, Bk, Ck, Dk = _blocks(variable_scale(Py, par), par)
    np.testing.assert_allclose(Dk, base[3] / t, rtol=1e-9)
    np.testing.assert_allclose(Ck[:, :1] * Bk[:1, :], base[2][:, :1] * base[1][:1, :] / t, rtol=1e-9)
    np.testing.assert_allclose(Ak, base[0], rtol=1e-12)


def test_lightly_damped_pole_does_not_set_the_scale():
    """CM4 has a pole pair with damping 1e-5 at 0.48 rad/s, where |G22| reaches 1e5; its optimal static
    gains are about -1.77 and -0.67 (a verified 0.816497 controller).  The quantile keeps the scale
    within a factor 100 of them (the maximum over the grid would put it at 1e-5)."""
    P = hj.compleib("CM4")
    par = hj.Parameterization(0, P.nu, P.ny)
    Dk = variable_scale(P, par)
    best = np.array([1.76994703, 0.66666667])
    assert np.all(np.abs(np.log10(best / Dk)) < 2)
    rate, gain, b, c = measurement_gains(P)
    assert gain < 1e3


def test_no_path_from_controls_to_measurements():
    """G22 = 0 (B2 = 0): unit scales rather than a division by zero."""
    P = hj.Plant(A=[[-1.0]], B1=[[1.0]], B2=[[0.0]], C1=[[1.0]], C2=[[1.0]], D11=[[0.0]], D12=[[1.0]], D21=[[1.0]])
    s = variable_scale(P, hj.Parameterization(1, 1, 1))
    assert np.all(np.isfinite(s)) and np.all(s > 0)
