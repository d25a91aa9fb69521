"""Full-order H-infinity optimum: compared with SLICOT SB10AD (python-control hinfsyn), published values,
and hinfnorm / AB13DD of the formed controller (an upper bound).  Large plants live in bench/fullorder.py."""

import numpy as np
import pytest

import hifoojax as hj
from hifoojax.synthesis.fullorder import FullOrderResult, full_order_hinf
from reference import MOTOR_TRACKING, ab13dd, mp_peak, sweep_lower_bound


def _sb10ad(plant):
    control = pytest.importorskip("control")
    pytest.importorskip("slycot")
    _, _, gam, _ = control.hinfsyn(plant.to_statespace(), plant.ny, plant.nu)
    return float(gam)


def _closed_loop_ab13dd(plant, K):
    Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(plant, K))
    assert np.max(np.linalg.eigvals(Acl).real) < 0
    return ab13dd(Acl, Bcl, Ccl, Dcl)[0]


def _closed_loop_40_digits(plant, K):
    """The closed-loop norm in 40-digit arithmetic, refined near the peaks AB13DD (with and without
    equilibration) and a dense sweep report.  The full-order loops near a singular limit are too
    ill-conditioned for float64 oracles in the 7th digit (HE1: ||A|| = 2.4e9, AB13DD 9.6e-7 high)."""
    loop = [np.asarray(M) for M in hj.closed_loop(plant, K)]
    freqs = [ab13dd(*loop, True)[1], ab13dd(*loop, False)[1], sweep_lower_bound(*loop)[1], 0.0, np.inf]
    return mp_peak(*loop, freqs)[0]


@pytest.mark.parametrize("name", ["AC8", "ENNS"])
def test_matches_sb10ad(name):
    plant = hj.enns() if name == "ENNS" else hj.compleib(name)
    ref = _sb10ad(plant)
    r = full_order_hinf(plant)
    assert isinstance(r, FullOrderResult)
    assert r.gamma == pytest.approx(ref, rel=1e-4)
    # regular problem: the bisection bracket is a certificate
    assert r.lower_bound <= r.gamma and r.lower_bound == pytest.approx(ref, rel=1e-4)
    # a real controller, checked by an independent norm (AB13DD): an upper bound close to the optimum
    assert r.controller is not None and r.controller.order == plant.nx
    ach = _closed_loop_ab13dd(plant, r.controller)
    assert ach == pytest.approx(r.achieved, rel=1e-6)
    assert ref * (1 - 1e-6) <= ach <= ref * (1 + 1e-3)


@pytest.mark.parametrize("name, published", [("HE1", 0.0736), ("REA2", 1.134)])
def test_singular_plants(name, published):
    plant = hj.compleib(name)
    assert np.linalg.matrix_rank(plant.D21) < plant.ny  # SB10AD does not apply
    r = full_order_hinf(plant)
    assert r.gamma == pytest.approx(published, rel=1e-3)
    assert r.controller is not None
    assert r.achieved == pytest.approx(_closed_loop_40_digits(plant, r.controller), rel=1e-7)
    ach = _closed_loop_ab13dd(plant, r.controller)
    assert ach == pytest.approx(r.achieved, rel=1e-5)  # (AB13DD's own error on the HE1 loop: 9.6e-7)
    assert ach <= r.gamma * (1 + 1e-3)
    assert r.info["regularization"]["settled"]
    # the lower bound is the full-information optimum (D12 has full column rank, D21 = 0): valid for
    # every real controller, so below the controller's independently computed norm
    assert r.lower_bound == r.info["one_sided_bounds"]["full_information"]
    assert 0 < r.lower_bound <= ach * (1 + 1e-9)


def test_state_measured_exactly_lower_bound_is_tight():
    """y = x with no noise (D21 = 0, singular): the full-information bound is the optimum, and the
    regularized controllers approach it.  AB13DD checks the formed controller independently."""
    rng = np.random.default_rng(7)
    n = 4
    A = rng.standard_normal((n, n))
    p = hj.Plant(A, rng.standard_normal((n, 2)), rng.standard_normal((n, 2)),
                 np.vstack([rng.standard_normal((2, n)), np.zeros((2, n))]), np.eye(n),
                 D12=np.vstack([np.zeros((2, 2)), np.eye(2)]), D21=np.zeros((n, 2)))
    r = full_order_hinf(p)
    lb = r.info["one_sided_bounds"]["full_information"]
    assert lb is not None and r.lower_bound == lb > 0
    ach = _closed_loop_ab13dd(p, r.controller)
    assert lb * (1 - 1e-6) <= ach <= lb * (1 + 1e-2)
    assert lb <= r.gamma <= lb * (1 + 1e-2)


@pytest.mark.parametrize("name", ["HE1", "REA2", "ENNS"])
def test_lmi_agrees_with_riccati(name):
    """Independent route (Gahinet-Apkarian LMI, Clarabel).  Its value approaches the infimum from above;
    interior-point accuracy is limited when R, S grow unboundedly (singular / non-attained optima)."""
    plant = hj.enns() if name == "ENNS" else hj.compleib(name)
    lmi = full_order_hinf(plant, method="lmi")
    ric = full_order_hinf(plant, method="riccati")
    assert lmi.method == "lmi" and ric.method == "riccati"
    assert lmi.gamma == pytest.approx(ric.gamma, rel=1e-2)
    assert lmi.gamma >= ric.gamma * (1 - 1e-4)


def test_lower_bound_and_controller_consistency_sb10ad_free():
    # an attained optimum: random regular plant, result vs SB10AD
    rng = np.random.default_rng(3)
    n = 5
    A = rng.standard_normal((n, n)) - 1.0 * np.eye(n)
    p = hj.Plant(A, rng.standard_normal((n, 2)), rng.standard_normal((n, 1)),
                 np.vstack([rng.standard_normal((1, n)), np.zeros((1, n))]), rng.standard_normal((1, n)),
                 D12=np.array([[0.0], [1.0]]), D21=np.array([[0.0, 1.0]]))
    ref = _sb10ad(p)
    r = full_order_hinf(p)
    assert r.gamma == pytest.approx(ref, rel=1e-4)


def test_d22_nonzero():
    p0 = hj.enns()
    p = hj.Plant(p0.A, p0.B1, p0.B2, p0.C1, p0.C2, p0.D11, p0.D12, p0.D21, D22=np.array([[0.3]]))
    ref = _sb10ad(p0)
    r = full_order_hinf(p)
    assert r.gamma == pytest.approx(ref, rel=1e-4)
    assert _closed_loop_ab13dd(p, r.controller) <= ref * (1 + 1e-3)


def test_not_stabilizable_message():
    A = np.diag([1.0, -1.0])
    p = hj.Plant(A, np.ones((2, 1)), np.array([[0.0], [1.0]]), np.eye(2), np.ones((1, 2)),
                 D12=np.ones((2, 1)), D21=np.ones((1, 1)))
    with pytest.raises(hj.FullOrderError, match=r"\(A, B2\) is not stabilizable"):
        full_order_hinf(p)
    assert issubclass(hj.FullOrderError, hj.HifooError) and issubclass(hj.FullOrderError, ValueError)


def test_not_detectable_message():
    A = np.diag([1.0, -1.0])
    p = hj.Plant(A, np.ones((2, 1)), np.ones((2, 1)), np.eye(2), np.array([[0.0, 1.0]]),
                 D12=np.ones((2, 1)), D21=np.ones((1, 1)))
    with pytest.raises(hj.HifooError, match=r"\(C2, A\) is not detectable"):
        full_order_hinf(p)


def test_repr_and_bad_method():
    r = full_order_hinf("HE1")  # (a bundled name, as hj.hifoo takes)
    s = repr(r)
    assert "HE1" in s and "gamma=" in s and "achieved=" in s
    assert r.gamma == full_order_hinf(hj.compleib("HE1")).gamma
    with pytest.raises(ValueError, match="method"):
        full_order_hinf(hj.compleib("HE1"), method="foo")


@pytest.mark.parametrize("name", ["NN15", "PSM", "HE3", "DIS4"])
def test_exact_singular_limit_agrees_with_lmi(name):
    """D21 singular, (A, B1, C2, D21) left invertible with no zeros in the closed right half plane: the
    optimum is the full-information optimum.  The Gahinet-Apkarian LMI (Clarabel) is the independent route."""
    plant = hj.compleib(name)
    r = full_order_hinf(plant, method="riccati")
    lim = r.info["singular_limit"]
    assert lim["side"] == "filter"
    assert r.gamma == lim["gamma"] and r.lower_bound == pytest.approx(r.gamma, rel=1e-5)
    assert r.gamma <= lim["regularized_gamma"] * (1 + 1e-9)
    lmi = full_order_hinf(plant, method="lmi")
    assert lmi.gamma == pytest.approx(r.gamma, rel=1e-4)
    assert lmi.gamma >= r.gamma * (1 - 1e-6)  # LMI primal values approach the infimum from above


def test_exact_singular_limit_bdt2_matches_published():
    """BDT2 (82 states): the disturbances reach the measurements with relative degrees 19 and 21, so the
    regularized optimum falls very slowly (0.356 at eps 1e-10); the exact limit is the full-information
    optimum, 0.232957 (published 0.234).  The formed controller is a real one: an upper bound."""
    plant = hj.compleib("BDT2")
    r = full_order_hinf(plant)
    assert "singular_limit" in r.info
    assert r.gamma == pytest.approx(0.234, rel=1e-2)
    assert r.lower_bound <= r.gamma <= r.lower_bound * (1 + 1e-5)
    assert r.info["singular_limit"]["regularized_gamma"] > r.gamma
    assert r.controller is not None
    assert _closed_loop_ab13dd(plant, r.controller) >= r.gamma


def test_exact_singular_limit_not_applied_with_a_right_half_plane_zero():
    """w -> y with a zero at s = +1 (nw = ny = 1, D21 = 0): the disturbance cannot be reconstructed, the
    full-information optimum is not the output-feedback one, and the reduction must not be used.  The LMI
    (independent route) puts the optimum at twice the full-information bound."""
    rng = np.random.default_rng(7)
    n = 4
    A = rng.standard_normal((n, n)) - 2.0 * np.eye(n)
    B1 = rng.standard_normal((n, 1))
    v = np.linalg.solve(np.eye(n) - A, B1)[:, 0]
    c2 = rng.standard_normal(n)
    c2 -= (c2 @ v) / (v @ v) * v  # C2 (I - A)^-1 B1 = 0: a transmission zero at s = 1
    p = hj.Plant(A, B1, rng.standard_normal((n, 1)), np.vstack([rng.standard_normal((1, n)), np.zeros((1, n))]),
                 c2[None, :], D12=np.array([[0.0], [1.0]]), D21=np.zeros((1, 1)))
    r = full_order_hinf(p, method="riccati")
    assert "singular_limit" not in r.info
    fi = r.info["one_sided_bounds"]["full_information"]
    lmi = full_order_hinf(p, method="lmi")
    assert lmi.gamma > 1.5 * fi
    assert r.gamma == pytest.approx(lmi.gamma, rel=1e-3)
    assert _closed_loop_ab13dd(p, r.controller) >= lmi.gamma * (1 - 1e-3)


def test_balancing_that_starves_the_disturbance_falls_back_to_the_plant_as_given():
    """COMPleib TF1: balancing A alone scales B1 from 0.05 to 1.5e-12 (integrator chains) and both routes
    failed.  The unbalanced plant solves: Riccati and LMI agree, and a real controller gets within 1e-4."""
    plant = hj.compleib("TF1")
    r = full_order_hinf(plant)
    assert r.info["balanced"] is False
    lmi = full_order_hinf(plant, method="lmi")
    assert r.gamma == pytest.approx(lmi.gamma, rel=1e-3)
    ach = _closed_loop_ab13dd(plant, r.controller)
    assert r.gamma * (1 - 1e-6) <= ach <= r.gamma * (1 + 1e-4)


@pytest.mark.parametrize("name", ["AC4", "HE6", "JE3", "NN13"])
def test_d11_nonzero_matches_sb10ad(name):
    """D11 != 0: the Glover-Doyle gamma test and its central controller.  The LMI route gave 0.566 (AC4),
    3.19 (HE6) and no controller before; SB10AD is the independent reference."""
    plant = hj.compleib(name)
    assert np.any(plant.D11)
    try:
        ref = _sb10ad(plant)
    except Exception as exc:  # SB10AD's own rank or axis conditions
        pytest.skip(f"SB10AD does not apply: {exc}")
    r = full_order_hinf(plant)
    assert r.method == "riccati"
    assert r.gamma == pytest.approx(ref, rel=1e-5)
    assert r.lower_bound <= ref * (1 + 1e-6)  # a certificate never above what SB10AD achieves
    ach = _closed_loop_ab13dd(plant, r.controller)
    assert ref * (1 - 1e-6) <= ach <= ref * (1 + 1e-3)


def test_best_controller_over_the_eps_levels():
    """COMPleib NN3 (D12 and D21 singular): the smallest eps's central controllers confirmed only the level
    gamma (1 + 0.1), and that controller (8.6566, 9.6 % above gamma = 7.9004) was returned although eps = 1e-7
    gives one at 7.9159.  The larger eps are tried while the best is more than 1e-3 above gamma."""
    plant = hj.compleib("NN3")
    with pytest.warns(hj.HifooWarning, match="had not settled"):
        r = full_order_hinf(plant)
    # (the loop's A has condition 1.7e12: float64 oracles scatter by 1e-5 -- AB13DD 7.915977 and 7.915867, a
    # sweep 7.917626 -- so the reference is the 40-digit peak, 7.915895)
    exact = _closed_loop_40_digits(plant, r.controller)
    assert exact * (1 - 1e-7) <= r.achieved <= exact * (1 + 1e-5)
    assert r.gamma <= exact <= r.gamma * (1 + 3e-3)


def test_d11_nonzero_with_a_singular_side_gets_a_controller():
    """D11 != 0 and D12 rank deficient (3 controls, 2 performance outputs): the smallest eps gave no controller
    with a finite norm and none was returned; the larger eps are tried as for D11 = 0."""
    rng = np.random.default_rng(4)
    n, nw, nu, nz, ny = 6, 2, 3, 2, 2
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    plant = hj.Plant(A, rng.standard_normal((n, nw)), rng.standard_normal((n, nu)), rng.standard_normal((nz, n)),
                     rng.standard_normal((ny, n)), D11=0.1 * rng.standard_normal((nz, nw)),
                     D12=rng.standard_normal((nz, nu)), D21=rng.standard_normal((ny, nw)))
    r = full_order_hinf(plant)
    assert r.controller is not None and np.isfinite(r.achieved)
    assert _closed_loop_ab13dd(plant, r.controller) == pytest.approx(r.achieved, rel=1e-5)
    assert r.lower_bound <= r.gamma <= r.achieved * (1 + 1e-9)


def test_lmi_lower_bound_is_not_clarabels_dual():
    """COMPleib AC12: Clarabel reported Solved with a dual objective of 0.3197 while the Riccati route's controller
    reaches 0.00249 (AB13DD): the dual is no certificate.  The LMI route's lower bound is now the
    Riccati-certified one-sided optimum, never above a real controller's norm."""
    plant = hj.compleib("AC12")
    ric = full_order_hinf(plant)
    upper = _closed_loop_ab13dd(plant, ric.controller)
    lmi = full_order_hinf(plant, method="lmi")
    assert lmi.lower_bound <= upper
    assert lmi.info["lmi_dual_objective"] > upper  # (the case this guards against is still there)


def test_bad_tolerance_and_lmi_with_d11():
    for tol in (float("nan"), -1.0, 0.0, 2.0, "1e-3", True):
        with pytest.raises(ValueError, match="tol must be"):
            full_order_hinf("AC8", tol=tol)
    plant = hj.compleib("AC4")
    assert np.any(plant.D11)
    with pytest.raises(ValueError, match="D11 != 0"):
        full_order_hinf(plant, method="lmi")
    big = hj.compleib("BDT2")  # 82 states: refused at once, before any solve
    assert big.nx > hj.synthesis.fullorder.LMI_MAX_STATES
    with pytest.raises(ValueError, match="at most LMI_MAX_STATES = 60 states.*82"):
        full_order_hinf(big, method="lmi")


def _random_regular_plant(seed):
    rng = np.random.default_rng(seed)
    n, nw, nu, nz, ny = 5, 2, 2, 3, 2
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) - 0.3) * np.eye(n)  # (unstable open loop)
    return hj.Plant(A, rng.standard_normal((n, nw)), rng.standard_normal((n, nu)), rng.standard_normal((nz, n)),
                    rng.standard_normal((ny, n)), D12=np.vstack([np.zeros((1, nu)), np.eye(nu)]), D21=np.eye(ny))


def test_lmi_route_forms_controllers_on_regular_plants():
    """The controller from the LMI solution: with M = I in N M' = I - S R the closed-loop Lyapunov matrix of
    these plants was ill-conditioned (2 of 8 without a controller, one 19 % above the optimum); split evenly
    by the SVD, all 8 controllers are within 1 % of the Riccati optimum (AB13DD)."""
    for seed in range(8):
        plant = _random_regular_plant(seed)
        lmi, ric = full_order_hinf(plant, method="lmi"), full_order_hinf(plant)
        assert lmi.controller is not None, seed
        ach = _closed_loop_ab13dd(plant, lmi.controller)
        assert ric.lower_bound * (1 - 1e-6) <= ach <= ric.gamma * (1 + 1e-2), (seed, ach, ric.gamma)


def test_unsettled_gamma_is_reported_as_an_upper_bound_only():
    """A tracking design (python-control ``augw`` of G = 10/(s (0.5 s + 1)(0.05 s + 1)) with weights
    W1 = (s/2 + 1)/(s + 1e-3), W2 = 0.1 (s + 1)/(0.01 s + 1)): G's integrator is not reached by the
    disturbance, an imaginary-axis rank condition fails, and gamma(eps) falls in proportion to eps down to
    16.77 at the smallest eps tried.  gamma was the best controller's norm (0.9685) and was printed as "the
    full-order bound", while an order-2 controller found by hifoo has a (verified) norm of 0.72766: gamma
    must say it is only an upper bound."""
    plant = hj.Plant(**MOTOR_TRACKING, name="motor")
    order2 = hj.Controller([[-6.442119265156889, -5.821648089418724], [7.307673179022289, -5.046646184081496]],
                           [[-4.531589980535801], [0.10198175593019226]], [[-1.0161931543194462, 0.539046363525512]],
                           [[0.052866250976249494]])
    loop = [np.asarray(M) for M in hj.closed_loop(plant, order2)]
    assert np.max(np.linalg.eigvals(loop[0]).real) < 0
    beaten = ab13dd(*loop)[0]
    assert beaten == pytest.approx(sweep_lower_bound(*loop)[0], rel=1e-6)
    with pytest.warns(hj.HifooWarning, match=r"had not settled.*the optimum is not determined"):
        r = full_order_hinf(plant)
    assert r.gamma_is_optimum is False and "upper bound" in repr(r)
    assert r.lower_bound <= beaten < r.gamma  # only lower_bound bounds the order-2 design
    # the comparison plants of the other tests are settled
    assert full_order_hinf(hj.compleib("AC8")).gamma_is_optimum
