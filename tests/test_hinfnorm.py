"""hj.hinfnorm against SLICOT AB13DD (with and without equilibration) and refined frequency sweeps."""

from pathlib import Path
import jax
import numpy as np
import pytest

import hifoojax as hj
from reference import (ab13dd, flat_system, mp_gain, mp_peak, random_stable_system, reference_hinf, sigma_max_at,
                       sweep_lower_bound)

from hifoojax.synthesis.verification import _host_level_set

pytest.importorskip("slycot")

RTOL = 1e-9  # hinfnorm certifies 1e-10; allow 10x for evaluation round-off at resonant peaks (cond ~ 1/damping)
SHAPES = [(n, m, p) for n in (1, 2, 3, 5, 8, 13, 20, 30, 45, 60) for (m, p) in ((1, 1), (2, 3))]
batched_norm = jax.jit(jax.vmap(lambda A, B, C, D: tuple(hj.hinf_info(A, B, C, D))[:4]))


@pytest.mark.parametrize("n,m,p", SHAPES)
def test_random_stable_systems_match_ab13dd(n, m, p):
    """10 seeded systems per shape (200 in all), half with D, a third with lightly damped resonances."""
    rng = np.random.default_rng(1000 * n + 10 * m + p)
    systems = [random_stable_system(rng, n, m, p, with_d=bool(i % 2), resonance=(i % 3 == 0)) for i in range(10)]
    A, B, C, D = (np.stack(x) for x in zip(*systems))
    gamma, omega, stable, certified = (np.asarray(v) for v in batched_norm(A, B, C, D))
    assert stable.all() and certified.all()
    for i, sysm in enumerate(systems):
        ref = max(ab13dd(*sysm, True)[0], ab13dd(*sysm, False)[0])
        lb, w_lb = sweep_lower_bound(*sysm, npoints=300)
        assert abs(gamma[i] - max(ref, lb)) <= 1e-7 * max(ref, lb), (i, gamma[i], ref, lb)
        if gamma[i] < lb * (1 - RTOL):
            # At a resonant peak the float64 sweep itself rounds up by ~cond * eps; 30 digits decide.
            # Seen on this machine: (45, 2, 3) #9 sweep 1.0e-9 above the 30-digit peak 574754.71609,
            # hinfnorm 5.6e-11 below it; (60, 1, 1) #3 sweep 1.6e-9 above, hinfnorm 2.6e-11 above.
            # (the sweep's point itself is the claim to check; the local search runs from the certified peak)
            exact = max(mp_peak(*sysm, [omega[i]], digits=30, iterations=30)[0], mp_gain(*sysm, w_lb, 30))
            assert gamma[i] >= exact * (1 - 2e-10), (i, gamma[i], exact, lb)  # certified to rtol 1e-10
        else:
            assert gamma[i] >= lb * (1 - RTOL)  # certified to rtol, never below a sweep
        np.testing.assert_allclose(sigma_max_at(*sysm, omega[i]), gamma[i], rtol=1e-9)
        # verify's host fallback (SciPy, nothing compiled), from the worst start: the larger of sigma_max(D)
        # and sigma_max(T(0)).  Certified except where the norm equals both end gains (documented), never off.
        A_, B_, C_, D_ = sysm
        sigma_d, sigma_0 = np.linalg.norm(D_, 2), np.linalg.norm(C_ @ np.linalg.solve(-A_, B_) + D_, 2)
        g_h, w_h, c_h = _host_level_set(A_, B_, C_, D_, max(sigma_d, sigma_0), 0.0, 1e-10)
        assert abs(g_h - max(ref, lb)) <= 1e-7 * max(ref, lb), (i, g_h, ref, lb)
        assert c_h or max(g_h - sigma_d, g_h - sigma_0) <= 1e-6 * g_h, (i, g_h, sigma_d, sigma_0)


def test_peak_at_zero_frequency():
    A, B, C, D = -np.eye(1), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))
    g, w = hj.hinfnorm(A, B, C, D)
    assert float(w) == pytest.approx(0.0, abs=1e-8) and float(g) == pytest.approx(1.0, rel=1e-12)


def test_peak_at_infinite_frequency():
    # T(s) = 3 - 1/(s+1): |T| rises from 2 at w=0 to 3 at infinity
    g, w = hj.hinfnorm(-np.eye(1), np.ones((1, 1)), -np.ones((1, 1)), 3 * np.ones((1, 1)))
    assert np.isinf(float(w)) and float(g) == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize("zeta", [1e-4, 1e-6, 1e-8])
def test_lightly_damped_resonance(zeta):
    """Second-order resonance wn^2/(s^2 + 2 zeta wn s + wn^2): peak 1/(2 zeta sqrt(1-zeta^2)) at wn sqrt(1-2zeta^2)."""
    wn = 37.0
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    B = np.array([[0.0], [wn**2]])
    C = np.array([[1.0, 0.0]])
    g, w = hj.hinfnorm(A, B, C, np.zeros((1, 1)))
    exact = 1 / (2 * zeta * np.sqrt(1 - zeta**2))
    assert float(g) == pytest.approx(exact, rel=1e-9)
    assert float(w) == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-6)


def test_resonance_hidden_between_grid_points_mimo():
    """A narrow resonance (damping 1e-7) buried in a MIMO system: a frequency grid misses it."""
    rng = np.random.default_rng(42)
    A, B, C, D = random_stable_system(rng, 12, 2, 2, with_d=True, resonance=False)
    wr, z = 3.3333, 1e-7
    A[:2, :2] = [[-z * wr, wr], [-wr, -z * wr]]
    A[:2, 2:] = 0.0
    ref = reference_hinf(A, B, C, D)
    g, _ = hj.hinfnorm(A, B, C, D)
    assert float(g) == pytest.approx(ref, rel=1e-7)


@pytest.mark.parametrize("cond_target", [1e3, 1e4])
def test_ill_conditioned_realization(cond_target):
    """A similarity transform with cond(S) ~ 1e3..1e4 (beyond that the rounded S A S^-1 is a different system) leaves the norm unchanged; AB13DD on the
    well-conditioned original is the reference, the sweep on the transformed system a lower bound."""
    rng = np.random.default_rng(7)
    # well-damped modes: a resonant system is itself changed by the rounding of S A S^-1
    A, B, C, D = random_stable_system(rng, 10, 2, 2, with_d=False, resonance=False)
    U, _, Vt = np.linalg.svd(rng.standard_normal((10, 10)))
    S = U @ np.diag(np.geomspace(1, cond_target, 10)) @ Vt
    Si = np.linalg.inv(S)
    At, Bt, Ct = S @ A @ Si, S @ B, C @ Si
    ref = ab13dd(A, B, C, D)[0]
    g, _ = hj.hinfnorm(At, Bt, Ct, D)
    assert float(g) == pytest.approx(ref, rel=1e-6)
    assert float(g) >= sweep_lower_bound(At, Bt, Ct, D, npoints=400)[0] * (1 - RTOL)


def _stable_compleib():
    names = []
    for name in ("CM4", "HF1", "AC6", "NN8", "DIS1", "PAS", "TF1", "IH", "CSE1", "EB1"):
        try:
            P = hj.compleib(name)
        except KeyError:
            continue
        if P.nx <= 250 and np.linalg.eigvals(P.A).real.max() < -1e-9:
            names.append(name)
    return names


@pytest.mark.parametrize("name", _stable_compleib())
def test_stable_compleib_open_loops(name):
    """Real (badly scaled) data: the plant's own (A, [B1 B2], [C1; C2], D) for stable COMPleib plants."""
    P = hj.compleib(name)
    B = np.hstack([P.B1, P.B2])
    C = np.vstack([P.C1, P.C2])
    D = np.block([[P.D11, P.D12], [P.D21, P.D22]])
    ref = reference_hinf(P.A, B, C, D)
    g, w = hj.hinfnorm(P.A, B, C, D)
    # CM4 has modes damped to 1e-5 with ||A|| ~ 2e5: two backward-stable evaluations of
    # sigma_max at the same frequency (LU vs Schur) differ by 2e-7 there.
    tol = 1e-6 if name == "CM4" else 1e-7
    assert float(g) == pytest.approx(ref, rel=tol)
    assert float(g) >= sweep_lower_bound(P.A, B, C, D, npoints=300)[0] * (1 - max(RTOL, tol))


def test_unstable_is_inf_with_finite_gradient():
    A = np.array([[0.1, 1.0], [0.0, -1.0]])
    B, C, D = np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1))
    g, w = hj.hinfnorm(A, B, C, D)
    assert np.isinf(float(g))
    grad = jax.grad(lambda A: hj.hinf_info(A, B, C, D).gamma)(A)
    assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.parametrize("n", [2, 20])  # the small-system path and the Schur-basis one (n > MANY_STATES)
def test_margin_counts_poles_near_the_axis_as_unstable(n):
    """``margin``: ``max Re eig(A) >= -margin`` gives ``+inf`` (and a zero gradient); below it the norm is
    the usual one (AB13DD and a sweep), concrete, jitted with a traced margin, and vmapped over margins."""
    rng = np.random.default_rng(7)
    A, B, C, D = random_stable_system(rng, n, 2, 2, with_d=True, resonance=False)
    A = A - (np.linalg.eigvals(A).real.max() + 1e-7) * np.eye(n)  # abscissa exactly -1e-7 (up to rounding)
    ref = reference_hinf(A, B, C, D)
    assert float(hj.hinf_info(A, B, C, D).gamma) == pytest.approx(ref, rel=1e-7)
    assert float(hj.hinf_info(A, B, C, D, margin=1e-8).gamma) == pytest.approx(ref, rel=1e-7)
    near = hj.hinf_info(A, B, C, D, margin=1e-6)
    assert np.isinf(float(near.gamma)) and not bool(near.stable) and not bool(near.certified)
    gammas = jax.jit(jax.vmap(lambda m: hj.hinf_info(A, B, C, D, margin=m).gamma))(np.array([0.0, 1e-8, 1e-6, 1.0]))
    np.testing.assert_allclose(np.asarray(gammas)[:2], ref, rtol=1e-7)
    assert np.all(np.isinf(np.asarray(gammas)[2:]))
    grad = jax.grad(lambda A: hj.hinf_info(A, B, C, D, margin=1e-6).gamma)(A)
    assert np.all(np.asarray(grad) == 0.0)
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="margin must be a finite number >= 0"):
            hj.hinf_info(A, B, C, D, margin=bad)


def test_gradient_matches_finite_differences_for_random_system():
    rng = np.random.default_rng(3)
    A, B, C, D = random_stable_system(rng, 6, 2, 2, with_d=True, resonance=False)
    f = jax.jit(lambda A, B, C, D: hj.hinf_info(A, B, C, D).gamma)
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(A, B, C, D)
    h = 1e-6
    for k, (M, G) in enumerate(zip((A, B, C, D), grads)):
        fd = np.zeros(M.shape)
        for idx in np.ndindex(M.shape):
            E = np.zeros(M.shape)
            E[idx] = h
            args_p = [A, B, C, D]
            args_m = [A, B, C, D]
            args_p[k] = M + E
            args_m[k] = M - E
            fd[idx] = (float(f(*args_p)) - float(f(*args_m))) / (2 * h)
        np.testing.assert_allclose(np.asarray(G), fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_warm_start_and_statespace_input():
    control = pytest.importorskip("control")
    rng = np.random.default_rng(11)
    A, B, C, D = random_stable_system(rng, 8, 1, 1, with_d=False, resonance=True)
    g1, w1 = hj.hinfnorm(A, B, C, D)
    g2, w2 = hj.hinfnorm(A, B, C, D, omega0=float(w1))
    g3, _ = hj.hinfnorm(control.ss(A, B, C, D))
    # each value is certified to within DEFAULT_RTOL (1e-10) below the true norm, so two of them
    # (cold and warm-started, possibly polished to different points of a narrow peak) agree to that
    assert float(g1) == pytest.approx(float(g2), rel=1e-10) == pytest.approx(float(g3), rel=1e-10)
    info = hj.hinf_info(A, B, C, D, float(w1))
    assert int(info.iterations) == 1


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="B: has shape"):
        hj.hinfnorm(-np.eye(2), np.ones((3, 1)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="entry"):
        hj.hinfnorm(np.array([[np.nan]]), np.ones((1, 1)), np.ones((1, 1)))
    with pytest.raises(ValueError, match="discrete"):
        control = pytest.importorskip("control")
        hj.hinfnorm(control.ss(0.5, 1, 1, 0, 0.1))


def test_jit_vmap_over_controllers_of_a_compleib_plant():
    P = hj.compleib("HE1")
    par = hj.Parameterization(0, P.nu, P.ny)
    f = jax.jit(jax.vmap(lambda x: hj.hinfnorm(*hj.closed_loop(P, par.to_controller(x)))[0]))
    X = np.random.default_rng(0).standard_normal((8, par.nvar))
    vals = np.asarray(f(X))
    for x, v in zip(X, vals):
        Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(P, par.to_controller(x)))
        if np.linalg.eigvals(Acl).real.max() >= 0:
            assert np.isinf(v)
        else:
            assert v == pytest.approx(reference_hinf(Acl, Bcl, Ccl, Dcl), rel=1e-7)


@pytest.mark.parametrize("order, reference", [(5, 1.1700489213954757), (6, 1.1389163189199107),
                                              (7, 1.1351980188211495)])
def test_level_near_sigma_max_of_d_is_not_underestimated(order, reference):
    """Closed loops an optimizer produced on ENNS by flattening the response towards sigma_max(D).
    Orders 5 and 6: the level is within 1e-6 and 1e-10 of ||D||, and the Hamiltonian's (D^T D - g^2 I)^-1
    makes its eigenvalues useless (||H|| = 6e10); hinfnorm returned 1.1411816 and 1.1388935, certified,
    where the reference (AB13DD, sweep) is 1.1700489 at 1.344 rad/s and 1.1389163 at 0.041 rad/s.
    Order 7 (level 1.6e-4 above ||D||, 9e-5 above ||T(0)||): a crossing at 0.345 rad/s had a real part
    of 9.4e-7 relative, just above the old imaginary-axis tolerance 1e-6, and the norm came out
    1.1348576 (certified) against 1.1351980 at 0.402 rad/s."""
    data = np.load(Path(__file__).parent / "data" / "enns_flat_loops.npz")
    K = hj.Controller(*(data[f"order{order}_{k}"] for k in ("Ak", "Bk", "Ck", "Dk")))
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(hj.enns(), K))
    assert reference_hinf(A, B, C, D) == pytest.approx(reference, rel=1e-9)
    info = hj.hinf_info(A, B, C, D, rtol=1e-10)
    assert bool(info.certified)
    assert abs(float(info.gamma) - reference) <= 1e-9 * reference
    gamma, _ = hj.hinfnorm(A, B, C, D)
    assert abs(float(gamma) - reference) <= 1e-7 * reference


@pytest.mark.parametrize("block", [4, 8])
def test_small_system_without_an_eigenvector_basis(block):
    """Small systems screen candidate frequencies in the eigenvector basis; a Jordan block (V singular)
    makes that basis useless, and the level test must still find and certify the true peak."""
    rng = np.random.default_rng(block)
    J = -0.5 * np.eye(block) + np.diag(np.ones(block - 1), 1)  # one defective eigenvalue
    R = np.array([[-1e-3, 3.0], [-3.0, -1e-3]])  # and a lightly damped resonance at 3 rad/s
    A = np.block([[J, np.zeros((block, 2))], [np.zeros((2, block)), R]])
    B = rng.standard_normal((block + 2, 2))
    C = rng.standard_normal((2, block + 2))
    D = 0.1 * rng.standard_normal((2, 2))
    info = hj.hinf_info(A, B, C, D)
    assert bool(info.certified)
    assert float(info.gamma) == pytest.approx(reference_hinf(A, B, C, D), rel=1e-9)


def test_ill_conditioned_loop_is_not_certified_low():
    """The closed loop of a regularized full-order AC10 controller (eps = 1e-5: observer gains of 1e10,
    entries of A up to 1.6e11).  The balanced Hamiltonian has norm 7e19, its eigenvalues miss every
    crossing, and hinfnorm used to return 2.7319 at 2.5e-5 rad/s as certified.  A 40-digit mpmath
    evaluation (LU solve of (jwI - A) X = B at 40 digits) gives sigma_max = 2.9449163603643 at 1 rad/s,
    so the norm is at least that (AB13DD is wrong the other way here: 13.76).  hinfnorm must either
    certify a value at least that large or say it could not."""
    d = np.load(Path(__file__).parent / "data" / "ac10_full_order_loop.npz")
    A, B, C, D = (d[k] for k in "ABCD")
    sigma_at_1 = 2.9449163603643034  # mpmath, 40 digits
    info = hj.hinf_info(A, B, C, D)
    assert bool(info.stable)
    assert (not bool(info.certified)) or float(info.gamma) >= sigma_at_1 * (1 - 1e-9)
    try:
        gamma, _ = hj.hinfnorm(A, B, C, D)
    except hj.NormNotCertifiedError:
        return
    assert float(gamma) >= sigma_at_1 * (1 - 1e-9)


def test_broad_flat_peak_with_nearly_double_crossings():
    """COMPleib HF2D10 with a static gain from a library sweep (entries ~3e6, a closed-loop pole at -5.2e6).
    The peak is broad and flat; at a level just below it the Hamiltonian's crossing pair is nearly double
    and its eigenvalues leave the axis by ~1e-3 relative, so with IMAG_RTOL = 1e-3 both crossings were
    missed and 161757.57 was certified.  The 40-digit mpmath peak (bench/compleib_sweep.py) is
    161790.545768297 at 0.1889606 rad/s."""
    P = hj.compleib("HF2D10")
    Dk = np.array([[-3036921.46388947, 1973309.530257634, -624702.0559190752],
                   [-115685.63933757381, 75171.27804301273, -23796.24973753843]])
    K = hj.Controller(np.zeros((0, 0)), np.zeros((0, P.ny)), np.zeros((P.nu, 0)), Dk)
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, K))
    info = hj.hinf_info(A, B, C, D)
    truth = 161790.545768297
    assert (not bool(info.certified)) or float(info.gamma) >= truth * (1 - 1e-8)
    assert float(info.gamma) == pytest.approx(truth, rel=1e-8)


def test_inverted_level_test_under_vmap():
    """Under vmap the level test picks the inverted system per lane before one Hamiltonian eigenvalue
    problem (a cond on a batched flag would run both).  A batch of the ENNS order-6 loop that needs the
    inverted system (level within 1e-10 of ||D||) and a loop of the same size that does not (the
    controller's Ck scaled by 0.8: norm 8.4, far above ||D||) must give each lane its own certified
    value: the AB13DD/sweep reference."""
    data = np.load(Path(__file__).parent / "data" / "enns_flat_loops.npz")
    Ks = [hj.Controller(*(data[f"order6_{k}"] for k in ("Ak", "Bk", "Ck", "Dk")))]
    Ks.append(hj.Controller(Ks[0].Ak, Ks[0].Bk, 0.8 * np.asarray(Ks[0].Ck), Ks[0].Dk))
    loops = [tuple(np.asarray(M) for M in hj.closed_loop(hj.enns(), K)) for K in Ks]
    refs = [reference_hinf(*L) for L in loops]
    assert refs[0] == pytest.approx(1.1389163189199107, rel=1e-9)
    stacked = [np.stack([L[i] for L in loops]) for i in range(4)]
    gamma, omega, stable, certified = batched_norm(*stacked)
    assert np.all(np.asarray(stable)) and np.all(np.asarray(certified))
    for g, r in zip(np.asarray(gamma), refs):
        assert abs(g - r) <= 1e-9 * r


def test_response_flat_at_both_ends_is_not_certified_low():
    """An ENNS order-6 loop from hifoo_orders (8ae3296): ||D|| = 1.1300291931 and ||T(0)|| = 1.1300291922
    (1e-9 apart), and a bump 5.4e-5 higher at 1.10 rad/s.  At the level ||D|| (1 + 1e-10) both the
    Hamiltonian and the inverted one are ill-conditioned, and hinfnorm "certified" ||D|| (the hifoo
    verification's sweep caught it).  The reference (AB13DD, refined sweep) is 1.1300907208848."""
    A, B, C, D = _enns_loop("order6b")
    reference = reference_hinf(A, B, C, D)
    assert reference == pytest.approx(1.1300907208848119, rel=1e-9)
    assert reference > np.linalg.norm(D, 2) * (1 + 5e-5)
    _assert_certified_peak(A, B, C, D, reference, 1.10, 1e-2)


def test_a_batch_of_large_systems_gives_each_system_its_own_result():
    """Above 16 states a vmap batch runs the level set one system after the other (no lane pays for
    the slowest one's iterations or for both branches of a cond).  Mixed systems in one batch (lanes
    that run the level test, an unstable one, one with a NaN entry) must give, lane by
    lane, bitwise the value, peak, flags and iteration count of an unbatched call, and the batched
    gradient must equal the unbatched one."""
    rng = np.random.default_rng(0)
    systems = [random_stable_system(rng, 24, 2, 3, with_d=i % 2 == 1, resonance=i % 3 == 0) for i in range(4)]
    systems += [systems[0], systems[1]]
    A, B, C, D = (np.stack(x) for x in zip(*systems))
    A[4] += 50.0 * np.eye(24)  # unstable
    B[5, 0, 0] = np.nan
    single = jax.jit(lambda A, B, C, D: tuple(hj.hinf_info(A, B, C, D)))
    batched = jax.jit(jax.vmap(lambda A, B, C, D: tuple(hj.hinf_info(A, B, C, D))))
    got = [np.asarray(v) for v in batched(A, B, C, D)]
    for i in range(6):
        want = [np.asarray(v) for v in single(A[i], B[i], C[i], D[i])]
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g[i], w)
    gamma, _, stable, certified, iterations = got[:5]
    # (the stable lanes took one and two level iterations before the large systems' polish was adaptive;
    # now one each)
    assert stable[:4].all() and certified[:4].all() and (iterations[:4] >= 1).all()
    assert np.isinf(gamma[4:]).all() and not stable[4:].any()
    grad_single = jax.jit(jax.grad(lambda A, B, C, D: hj.hinf_info(A, B, C, D).gamma))
    grad_batched = jax.jit(jax.vmap(jax.grad(lambda A, B, C, D: hj.hinf_info(A, B, C, D).gamma)))
    gb = np.asarray(grad_batched(A[:4], B[:4], C[:4], D[:4]))
    for i in range(4):
        np.testing.assert_allclose(gb[i], np.asarray(grad_single(A[i], B[i], C[i], D[i])), rtol=1e-12, atol=1e-300)


def test_bound_stops_before_the_level_test_only_above_the_norm():
    """``hinf_info(..., bound=b)`` (an optimizer's line search: "is the norm above b?").  Below the norm
    (above 16 states) it returns a gain between ``b`` and the norm, flagged ``bounded`` and not
    certified, without a Hamiltonian; above the norm it returns bitwise the certified result; at 16
    states or fewer the bound is ignored."""
    rng = np.random.default_rng(5)
    A, B, C, D = random_stable_system(rng, 24, 2, 3, with_d=True, resonance=True)
    ref = reference_hinf(A, B, C, D)
    exact = hj.hinf_info(A, B, C, D)
    assert bool(exact.certified) and float(exact.gamma) == pytest.approx(ref, rel=1e-7)
    low = hj.hinf_info(A, B, C, D, bound=0.5 * ref)
    assert bool(low.bounded) and not bool(low.certified) and int(low.iterations) == 0
    assert 0.5 * ref <= float(low.gamma) <= ref * (1 + 1e-9)
    assert float(low.gamma) == pytest.approx(sigma_max_at(A, B, C, D, float(low.omega)), rel=1e-9)
    high = hj.hinf_info(A, B, C, D, bound=2.0 * ref)
    assert not bool(high.bounded)
    for got, want in zip(tuple(high), tuple(exact)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    small = random_stable_system(rng, 6, 2, 2, with_d=True, resonance=False)
    s_exact, s_low = hj.hinf_info(*small), hj.hinf_info(*small, bound=0.0)
    # (two programs compiled apart may round differently in the last bits: the same value, not the same bits)
    assert not bool(s_low.bounded) and bool(s_low.certified)
    assert float(s_low.gamma) == pytest.approx(float(s_exact.gamma), rel=1e-13)


def test_poles_from_the_schur_diagonal_or_geev_near_the_axis():
    """Above 16 states the poles come from the Schur factor already computed for the responses, except
    near the imaginary axis (within POLE_GUARD ||A||_1), where stability is decided by LAPACK's geev."""
    from hifoojax import _lapack
    from hifoojax.objectives import hinf as H

    rng = np.random.default_rng(7)
    V = rng.standard_normal((24, 24))
    far = V @ np.diag(-rng.uniform(0.5, 5.0, 24)) @ np.linalg.inv(V)
    near = V @ np.diag(np.r_[-1e-14, -rng.uniform(0.5, 5.0, 23)]) @ np.linalg.inv(V)
    for A, from_geev in ((far, False), (near, True)):
        resp = H._prepare(A, np.ones((24, 1)), np.ones((1, 24)), np.zeros((1, 1)))
        poles = np.asarray(H._poles_from_schur(jax.numpy.asarray(A), resp.U))
        ref = np.linalg.eigvals(A)
        np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(ref), rtol=1e-9, atol=1e-9)
        same = np.array_equal(poles, np.asarray(_lapack.eigvals(A)))
        assert same == from_geev


@pytest.mark.parametrize("n", [2, 3, 8, 31])
def test_complex_schur_from_the_real_one(n):
    """The responses' basis: ``A = W U W^H`` with ``U`` upper triangular (the eigenvalues on its diagonal,
    geev's up to rounding) and ``W`` unitary, from LAPACK's real Schur form (all its 2x2 blocks at once)."""
    from hifoojax import _lapack
    from hifoojax.objectives import hinf as H

    A = np.random.default_rng(n).standard_normal((n, n))
    U, W = (np.asarray(M) for M in jax.jit(H._complex_schur)(*_lapack.schur(A)))
    assert np.count_nonzero(np.tril(U, -1)) == 0
    np.testing.assert_allclose(W @ U @ W.conj().T, A, atol=1e-13 * n)
    np.testing.assert_allclose(W.conj().T @ W, np.eye(n), atol=1e-14 * n)
    ref = np.linalg.eigvals(A)
    assert max(np.min(np.abs(ref - lam)) for lam in np.diag(U)) <= 1e-12 * n


def test_narrow_bump_whose_crossings_merged_off_the_axis_is_not_missed():
    """An ENNS order-6 loop from the hifoo_orders chain at d088f0e: ||D|| = 1.1298720927 and ||T(0)|| =
    1.1298691266 (5e-6 apart), and a narrow bump 3.8e-4 higher at 2.0 rad/s.  At the level ||D|| (1 + 1e-10)
    the inverted Hamiltonian (norm 4.3e8) shows the bump's two crossings as one eigenvalue pair 1.13e-2
    (relative) off the axis, outside IMAG_RTOL, and hinfnorm "certified" ||D|| in one iteration.  The gain
    at the frequencies of such near-axis eigenvalues is tested too (NEAR_AXIS_RTOL)."""
    A, B, C, D = _enns_loop("order6c")
    reference = reference_hinf(A, B, C, D)
    assert reference == pytest.approx(1.130303717891, rel=1e-9)
    assert reference > np.linalg.norm(D, 2) * (1 + 3e-4)
    _assert_certified_peak(A, B, C, D, reference, 1.99652, 1e-3)


def test_narrow_bump_whose_crossings_both_left_the_band_is_not_missed():
    """An ENNS order-7 loop from the same chain at e09fb90: ||D|| = 1.1297557563 and a bump 3.5e-5 higher
    between 0.597 and 0.643 rad/s.  In the level test on the balanced system its two crossings came out as
    eigenvalues at 0.58 and 0.66 rad/s, both outside IMAG_RTOL: testing their own frequencies misses the
    bump, their midpoint does not (near-axis eigenvalues also count as crossings)."""
    A, B, C, D = _enns_loop("order7b")
    reference = reference_hinf(A, B, C, D)
    assert reference == pytest.approx(1.129795292158, rel=1e-9)
    assert reference > np.linalg.norm(D, 2) * (1 + 3e-5)
    _assert_certified_peak(A, B, C, D, reference, 0.62436, 1e-3)


def _assert_certified_peak(A, B, C, D, reference, omega, omega_rtol):
    """hinf_info at rtol 1e-10 certifies ``reference`` to 1e-9, at ``omega`` (relative ``omega_rtol``)."""
    info = hj.hinf_info(A, B, C, D, rtol=1e-10)
    assert bool(info.certified)
    assert abs(float(info.gamma) - reference) <= 1e-9 * reference
    assert float(info.omega) == pytest.approx(omega, rel=omega_rtol)


def _enns_loop(name):
    """Closed loop ``(A, B, C, D)`` of the ENNS controller ``name`` stored in tests/data/enns_flat_loops.npz."""
    data = np.load(Path(__file__).parent / "data" / "enns_flat_loops.npz")
    K = hj.Controller(*(data[f"{name}_{k}"] for k in ("Ak", "Bk", "Ck", "Dk")))
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(hj.enns(), K))
    return A, B, C, D


@pytest.mark.parametrize("name", ["allpass_a", "allpass_b", "allpass_c"])
def test_flat_bump_on_an_all_pass_is_not_missed(name):
    """Seeded flat systems (tests/reference.py's kind: an inner system plus a resonance 1e-7 high, in a basis
    of condition up to 1e4) that the level test "certified" 4e-8 (b) and 1e-8 (c) low, and (a) 4e-9 low in
    one process but not in another (such perturbed eigenvalues depend on rounding): the bump's two
    crossings came out as one pair 1e-2 off the axis, at frequencies outside the bump (a, b), or not at
    all (c, whose polish from a far midpoint stopped on the bump's slope).  The probes around off-axis
    crossings and the polish of the best candidate find them.  Reference: 40-digit gains refined from the
    refined sweep's peak (stored, ``mp_peak``)."""
    data = np.load(Path(__file__).parent / "data" / "flat_allpass_loops.npz")
    A, B, C, D = (data[f"{name}_{k}"] for k in "ABCD")
    truth, w_truth = data[f"{name}_mp_peak"]
    assert np.linalg.norm(D, 2) == pytest.approx(1.0, abs=1e-14) and 1e-7 < truth - 1.0 < 1e-5
    info = hj.hinf_info(A, B, C, D, rtol=1e-10)
    assert bool(info.certified)
    assert abs(float(info.gamma) - truth) <= 1e-10 * truth
    assert float(info.omega) == pytest.approx(w_truth, rel=1e-3)


@pytest.mark.parametrize("case, within", [("s36", 1e-11), ("s159", 5e-9), ("s84", 5e-9), ("s124", 1e-7), ("s123", 1e-7)])
def test_the_higher_of_two_near_equal_peaks_is_found(case, within):
    """Two channels with resonant peaks of nearly the same height decades apart (a review's seeded family:
    modes from 1e-4 to 1e4 rad/s, damping down to 1e-5, a mild similarity).  The level test "certified" the
    lower peak, 3e-8 .. 1.5e-7 below the norm: at a sharp resonance the Schur-basis gain erred low at the
    higher peak's midpoint (s159, s84, s124, s123), or high at the lower peak itself, so that its level lay
    above the other one (s36: 1.00000004 against a direct 0.99999985; the norm 1.0 at 6.98 rad/s).  The
    close candidates' direct gains and the test again at the direct gain find the higher peak, and leave it
    uncertified: there the two bases disagree by more than rtol (s159: 4.6e-8), or the lower peak is
    bracketed only to 2e-7 (s36).  Reference: the review's 40-digit peak (stored), and a 40-digit gain at
    its frequency here; ``within`` allows for float64 evaluation error at the sharpest peaks (2e-8 and 6e-8
    at s124's and s123's)."""
    data = np.load(Path(__file__).parent / "data" / "two_peak_loops.npz")
    A, B, C, D = (data[f"{case}_{k}"] for k in "ABCD")
    truth, w_truth = data[f"{case}_mp_peak"]
    assert mp_gain(A, B, C, D, float(w_truth)) == pytest.approx(truth, rel=1e-12)
    info = hj.hinf_info(A, B, C, D)
    assert not bool(info.certified)
    assert abs(float(info.gamma) - truth) <= within * truth
    assert abs(np.log(float(info.omega) / w_truth)) <= 1e-3  # (the peak decades away before)


def test_flat_all_pass_family_stays_within_the_documented_resolution():
    """On seeded flat systems (an inner system plus a resonance, reference.flat_system) the level test is
    ill-conditioned: hinfnorm either raises NormNotCertifiedError or returns a value at most
    FLAT_RESOLUTION below the refined sweep (a lower bound of the norm).  This is a limitation, documented in
    hinfnorm; the test keeps it from growing."""
    from hifoojax.objectives.hinf import FLAT_RESOLUTION

    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(24):
        A, B, C, D = flat_system(rng, 3, 3)
        try:
            gamma = float(hj.hinfnorm(A, B, C, D)[0])
        except hj.NormNotCertifiedError:
            continue
        lower = sweep_lower_bound(A, B, C, D)[0]
        worst = min(worst, (gamma - lower) / lower)
    assert worst >= -FLAT_RESOLUTION


def test_bump_on_a_loop_flat_at_both_ends_is_found_from_a_higher_rung():
    """An ENNS order-6 loop from the chain at a94ec8e with gs_stall=10: ||D|| = 1.129894080060 and
    ||T(0)|| 4e-10 below it, a bump 1e-3 higher at 1.027 rad/s between the pole frequencies (no screening
    point near it).  Under jit the flat test at ||D|| (1 + 1e-6) lost the bump's crossings (an eager call
    of the same test found them), hinf_info returned ||D|| uncertified, and the optimizer drove to it:
    hifoo's verification reported 1.131010 with value_certified False, above the order-5 controller it
    started from.  The levels of the ladder _FLAT_LADDER (1e-3 first) find it."""
    A, B, C, D = _enns_loop("order6d")
    reference = reference_hinf(A, B, C, D)
    assert reference == pytest.approx(1.131010185175, rel=1e-9)
    assert np.linalg.norm(D, 2) == pytest.approx(1.129894080060, rel=1e-11)
    _assert_certified_peak(A, B, C, D, reference, 1.02699, 1e-3)


def _balance_all_sweeps(A, B, C, sweeps=16):
    """NumPy reference of the balancing: every one of ``sweeps`` simultaneous power-of-two sweeps."""
    A = np.array(A, dtype=float)
    n = A.shape[0]
    d = np.ones(n)
    off = 1.0 - np.eye(n)
    for _ in range(sweeps):
        absA = np.abs(A) * off
        c, r = absA.sum(axis=0), absA.sum(axis=1)
        ok = (c > 0) & (r > 0) & np.isfinite(c) & np.isfinite(r)
        e = np.round(0.5 * np.log2(np.where(ok, r, 1.0) / np.where(ok, c, 1.0)))
        f = np.exp2(np.clip(np.where(ok, e, 0.0), -64, 64))
        A, d = A * f[None, :] / f[:, None], d * f
    return A, B / d[:, None], C * d[None, :]


@pytest.mark.parametrize("name", ["HE1", "REA2", "AC8", "NN1"])
def test_balancing_stops_early_with_the_result_of_every_sweep(name):
    """HE1's and REA2's loops alternate between two scalings; the loop stops at the first repeat (or at a
    sweep that scales nothing) and must give bitwise what all 16 sweeps give."""
    from hifoojax.objectives import hinf as H

    plant = hj.compleib(name)
    rng = np.random.default_rng(7)
    balance = jax.jit(H._balance)
    for _ in range(5):
        K = hj.Controller(np.zeros((0, 0)), np.zeros((0, plant.ny)), np.zeros((plant.nu, 0)),
                          rng.standard_normal((plant.nu, plant.ny)) * 10.0 ** rng.uniform(-1, 3))
        A, B, C, _ = (np.asarray(M) for M in hj.closed_loop(plant, K))
        got = [np.asarray(M) for M in balance(A, B, C)]
        for g, want in zip(got, _balance_all_sweeps(A, B, C)):
            np.testing.assert_array_equal(g, want)


def test_adaptive_polish_reaches_a_peak_the_fixed_schedule_stops_short_of():
    """A resonance |1 / (1 - u^2 + 2 j zeta u)| (zeta = 0.05) polished from 3 % above its peak at
    sqrt(1 - 2 zeta^2) with a first step of 1e-2: the fixed schedule moves about 1.1 % at most."""
    from hifoojax.objectives import hinf as H

    zeta = 0.05
    sigma = lambda w: 1.0 / jax.numpy.abs(1.0 - w**2 + 2j * zeta * w)  # noqa: E731
    peak_w = np.sqrt(1 - 2 * zeta**2)
    peak = 1.0 / (2 * zeta * np.sqrt(1 - zeta**2))
    start = 1.03 * peak_w
    g_fixed, w_fixed = H._polish_with(sigma, sigma(start), start, 1e-2)
    g_adapt, w_adapt = H._polish_with(sigma, sigma(start), start, 1e-2, adaptive=True)
    assert abs(np.log(float(w_adapt) / peak_w)) < 1e-6
    assert float(g_adapt) == pytest.approx(peak, rel=1e-12)
    assert abs(np.log(float(w_fixed) / peak_w)) > 1e-2  # (why small systems use the adaptive rule)
    assert sigma(start) <= float(g_fixed) < float(g_adapt)


@pytest.mark.parametrize("name", ["AC8", "DIS1"])
def test_screened_peak_of_a_small_loop_needs_no_second_level_test(name):
    """The screening (modal candidates, then an adaptive polish) lands on the global peak, so the level
    test's first Hamiltonian already certifies it: before, 27 % (AC8) and 64 % (DIS1) of
    random stabilizing gains needed a second one.  Values against AB13DD and the sweep."""
    plant = hj.compleib(name)
    rng = np.random.default_rng(3)

    def loop_of(Dk):
        K = hj.Controller(np.zeros((0, 0)), np.zeros((0, plant.ny)), np.zeros((plant.nu, 0)), Dk)
        loop = tuple(np.asarray(M) for M in hj.closed_loop(plant, K))
        return loop, np.max(np.linalg.eigvals(loop[0]).real) < 0

    # a stabilizing gain (AC8 is open-loop unstable; a quarter of 0.03 N(0, 1) gains stabilize it), then
    # random stabilizing gains within 5 % of it
    K0 = next(Dk for Dk in (0.03 * rng.standard_normal((plant.nu, plant.ny)) for _ in range(200)) if loop_of(Dk)[1])
    loops = []
    for _ in range(400):
        if len(loops) == 40:
            break
        loop, stable = loop_of(K0 + 0.05 * np.abs(K0).mean() * rng.standard_normal(K0.shape))
        if stable:
            loops.append(loop)
    assert len(loops) == 40
    A, B, C, D = (np.stack(x) for x in zip(*loops))
    info = [np.asarray(v) for v in jax.jit(jax.vmap(lambda *s: tuple(hj.hinf_info(*s))))(A, B, C, D)]
    gamma, iters = info[0], info[4]
    assert info[3].all()
    assert np.mean(iters == 1) >= 0.95, np.bincount(iters)
    for i, loop in enumerate(loops[:10]):
        assert gamma[i] == pytest.approx(reference_hinf(*loop), rel=1e-7)


def test_level_peaks_of_a_near_optimal_loop_need_no_second_level_test():
    """Near AC8's order-0 optimum the gains at 0, ~0.75 and ~11.7 rad/s are level (within 1e-6).
    tests/data/ac8_near_optimal_gains.npz holds 40 static gains from a hifoo run's line searches at
    which the screening polished only its best candidate (often omega = 0) and every one needed a
    second Hamiltonian eigenvalue problem.  With the three highest screened peaks polished, the first
    level test certifies.  Values against AB13DD and the sweep."""
    plant = hj.compleib("AC8")
    gains = np.load(Path(__file__).parent / "data" / "ac8_near_optimal_gains.npz")["Dk"]
    loops = [tuple(np.asarray(M) for M in hj.closed_loop(
        plant, hj.Controller(np.zeros((0, 0)), np.zeros((0, plant.ny)), np.zeros((plant.nu, 0)), Dk)))
        for Dk in gains]
    A, B, C, D = (np.stack(x) for x in zip(*loops))
    info = [np.asarray(v) for v in jax.jit(jax.vmap(lambda *s: tuple(hj.hinf_info(*s))))(A, B, C, D)]
    gamma, certified, iters = info[0], info[3], info[4]
    assert certified.all()
    assert np.mean(iters == 1) >= 0.95, np.bincount(iters)
    for i in range(0, len(loops), 4):
        assert gamma[i] == pytest.approx(reference_hinf(*loops[i]), rel=1e-7)


@pytest.mark.parametrize("n", [1, 5, 31, 33, 70, 257])
def test_triangular_eigenvectors_solve_the_eigen_equation(n):
    """The modal basis of a large system's screening: unit upper triangular ``X`` with ``U X = X diag(U)``,
    against NumPy's eigenvectors scaled to the same unit entry (sizes across the row blocks' boundaries)."""
    from hifoojax.objectives import hinf as H

    rng = np.random.default_rng(n)
    U = np.triu(0.3 * (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))), 1)
    U += np.diag(3.0 * (rng.standard_normal(n) + 1j * rng.standard_normal(n)))
    X = np.asarray(jax.jit(H._triangular_eigenvectors)(U))
    assert np.count_nonzero(np.tril(X, -1)) == 0 and np.all(np.diag(X) == 1.0)
    assert np.max(np.abs(U @ X - X * np.diag(U)[None])) <= 1e-14 * np.max(np.abs(U)) * np.max(np.abs(X))
    lam, V = np.linalg.eig(U)
    for k in range(n):
        v = V[:, np.argmin(np.abs(lam - U[k, k]))]
        np.testing.assert_allclose(v / v[k], X[:, k], rtol=0, atol=1e-11 * np.max(np.abs(X[:, k])))


def test_three_channel_closed_form_matches_the_svd():
    """The screening's ``sigma_max`` of ``(p, 3)`` and ``(3, m)`` responses without LAPACK: 1e-14 on generic
    matrices, about ``sqrt(eps)`` at worst where the two largest singular values coincide."""
    from hifoojax.objectives import hinf as H

    rng = np.random.default_rng(3)
    T = rng.standard_normal((500, 5, 3)) + 1j * rng.standard_normal((500, 5, 3))
    T *= 10.0 ** rng.uniform(-8, 8, (500, 1, 1))
    for M in (T, np.swapaxes(T, 1, 2)):
        ref = np.linalg.svd(M, compute_uv=False)[:, 0]
        assert np.max(np.abs(np.asarray(H._largest_singular_values(M, approximate=True)) - ref) / ref) <= 1e-14
    U, _ = np.linalg.qr(rng.standard_normal((5, 5)) + 1j * rng.standard_normal((5, 5)))
    V, _ = np.linalg.qr(rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3)))
    for gap in (1e-4, 1e-8, 1e-12, 0.0):
        for third in (0.0, 0.5, 1.0):
            M = U[:, :3] @ np.diag([1.0 + gap, 1.0, third]) @ V
            s = float(H._largest_singular_values(M[None], approximate=True)[0])
            assert abs(s - (1.0 + gap)) <= 4 * np.sqrt(np.finfo(float).eps), (gap, third, s)


@pytest.mark.parametrize("block", [3, 4, 8])
def test_large_system_without_an_eigenvector_basis_screens_in_the_schur_basis(block):
    """Above MANY_STATES the screening runs in the eigenvector basis only where its gains agree with the
    exact ones: a Jordan block (hidden by a similarity) makes them disagree, the exact screening takes
    over, and the norm is still certified and right."""
    import jax.numpy as jnp
    from hifoojax.objectives import hinf as H

    rng = np.random.default_rng(block)
    extra = 16
    n = block + 2 + extra
    A = np.zeros((n, n))
    A[:block, :block] = -0.5 * np.eye(block) + np.diag(np.ones(block - 1), 1)
    A[block:block + 2, block:block + 2] = [[-1e-3, 3.0], [-3.0, -1e-3]]
    Q = rng.standard_normal((extra, extra))
    A[block + 2:, block + 2:] = Q - (np.max(np.linalg.eigvals(Q).real) + 1.0) * np.eye(extra)
    S = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    A = S @ A @ np.linalg.inv(S)
    B, C, D = rng.standard_normal((n, 2)), rng.standard_normal((2, n)), 0.1 * rng.standard_normal((2, 2))

    def trusted(A, B, C, D):
        A, B, C = H._balance(A, B, C)
        resp = H._prepare(A, B, C, D)
        poles = jnp.diagonal(resp.U)
        grid = jnp.geomspace(1e-3, 1e3, H._GRID_POINTS)
        return H._modal_seed_peak(resp, H._modal_from_schur(resp), *H._screening_candidates(poles, jnp.asarray(0.0), grid))[0]

    assert not bool(jax.jit(trusted)(A, B, C, D))
    info = hj.hinf_info(A, B, C, D)
    assert bool(info.certified)
    assert float(info.gamma) == pytest.approx(reference_hinf(A, B, C, D), rel=1e-9)


@pytest.mark.parametrize("n", [20, 45])
def test_large_systems_with_three_channels_match_ab13dd(n):
    """Responses with ``min(p, m) = 3`` (AC10's loops are 5 x 3): screened by the closed form, certified
    with LAPACK's SVD; 6 seeded systems per size, a third with resonances."""
    rng = np.random.default_rng(7 * n)
    systems = [random_stable_system(rng, n, 3, 5, with_d=bool(i % 2), resonance=(i % 3 == 0)) for i in range(6)]
    A, B, C, D = (np.stack(x) for x in zip(*systems))
    gamma, _, stable, certified = (np.asarray(v) for v in batched_norm(A, B, C, D))
    assert stable.all() and certified.all()
    for i, sysm in enumerate(systems):
        ref = max(ab13dd(*sysm, True)[0], ab13dd(*sysm, False)[0], sweep_lower_bound(*sysm, npoints=300)[0])
        assert abs(gamma[i] - ref) <= 1e-7 * ref, (i, gamma[i], ref)


def test_a_bump_between_ill_conditioned_crossings_is_found():
    """An ENNS order-5 loop (hifoo_orders at 1fef003) flat to 5e-5: the level 1.2e-6 above ``||D||`` uses the
    inverted system, whose Hamiltonian (norm 2e8) put a bump's crossings at 2.0136 and 2.0411 rad/s while the
    bump is above the level only on [2.0264, 2.0272]; the best candidate was the current peak at 0.041 rad/s,
    and the norm came out 1.1304862110, 3.5e-7 low, "certified".  The reference (AB13DD both ways and a
    refined sweep) is 1.1304866063 at 2.0268 rad/s."""
    from reference import reference_hinf

    K = hj.Controller(
        Ak=np.array([[-0.1533664594077265, -0.11627999553073362, -1.6866756199073356, -0.4128859282100149, -1.8789346492934231], [-0.6004658250597065, -0.931672240267622, 0.25985787791236475, 0.524775980282656, -0.0703965866333552], [1.091354228497613, 0.4375802959322185, -0.5104777828488095, 0.11237694941024098, 0.019829281035078517], [0.328813111390226, 0.033054391603988716, 0.3024054571014623, -0.8343511846573903, 0.8754498507669968], [0.2925046147905154, 1.1915734917435619, 1.1020672849075175, -1.8511859770815355, 1.0089260840307772]]),
        Bk=np.array([[0.04730710180532151], [0.928733343265578], [-1.1810106006585888], [0.317738733646231], [0.43197834531111656]]),
        Ck=np.array([[0.7022316392083509, 1.031753883508471, -0.8329853170093096, -0.4007729207959913, -0.9844188467885021]]),
        Dk=np.array([[-1.1304855419800606]]))
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(hj.enns(), K))
    ref = reference_hinf(A, B, C, D)
    for rtol in (1e-8, 1e-10, 1e-12):
        info = hj.hinf_info(A, B, C, D, rtol=rtol)
        assert bool(info.certified)
        assert float(info.gamma) == pytest.approx(ref, rel=1e-9), rtol
        assert float(info.omega) == pytest.approx(2.0268, rel=1e-3)


def _ill_conditioned_resonant_system():
    """Three lightly damped modes (zeta 0.0037-0.073) in a basis of condition number 4.5e4 (a reviewer's
    random case): float64 gains near the 23.52 rad/s peak are only good to ~5e-7 relative."""
    import scipy.linalg

    rng = np.random.default_rng(11)
    for k in range(26):
        blocks = []
        for _ in range(3):
            z, wn = 10 ** rng.uniform(-4, -0.5), 10 ** rng.uniform(-2, 3)
            blocks.append(np.array([[-z * wn, wn * np.sqrt(1 - z * z)], [-wn * np.sqrt(1 - z * z), -z * wn]]))
        A = scipy.linalg.block_diag(*blocks)
        T = rng.normal(size=(6, 6))
        A = T @ A @ np.linalg.inv(T)
        B, C, D = rng.normal(size=(6, 2)), rng.normal(size=(2, 6)), rng.normal(size=(2, 2)) * (k % 2)
    return A, B, C, D


def test_a_looser_rtol_accepts_a_disagreement_of_the_bases_within_it():
    """The level test's Schur-basis gain (46100.6176) and the direct one (46100.5359) differ by 1.8e-6, more
    than CONSISTENCY_RTOL: at the default rtol the value is not certified (an error from hinfnorm), but a
    caller asking for 1e-5 gets it, within 1e-5 of the 30-digit peak (46100.54116)."""
    A, B, C, D = _ill_conditioned_resonant_system()
    with pytest.raises(hj.NormNotCertifiedError):
        hj.hinfnorm(A, B, C, D)
    with pytest.raises(hj.NormNotCertifiedError):
        hj.hinfnorm(A, B, C, D, rtol=1e-6)
    gamma, omega = hj.hinfnorm(A, B, C, D, rtol=1e-5)
    exact, _ = mp_peak(A, B, C, D, [float(omega)], digits=30, iterations=30)
    assert abs(float(gamma) - exact) <= 1e-5 * exact


def test_an_all_pass_is_certified_to_the_flat_resolution_and_the_error_says_so():
    """(s - 1)/(s + 1): the gain is 1 at every frequency.  The level test certifies a response flat at both
    ends only to FLAT_RESOLUTION; at the default rtol hinfnorm raises, with a message that says why and
    what to pass; with rtol=1e-6 it returns 1."""
    from hifoojax.objectives.hinf import FLAT_RESOLUTION

    A, B, C, D = -np.eye(1), np.ones((1, 1)), -2.0 * np.ones((1, 1)), np.ones((1, 1))
    with pytest.raises(hj.NormNotCertifiedError, match=r"flat at both ends.*pass rtol=1e-06"):
        hj.hinfnorm(A, B, C, D)
    gamma, _ = hj.hinfnorm(A, B, C, D, rtol=FLAT_RESOLUTION)
    assert abs(float(gamma) - 1.0) <= 1e-12


def test_hinf_info_takes_a_statespace_like_hinfnorm():
    control = pytest.importorskip("control")
    sys = control.ss(-1.0, 1.0, 1.0, 0.5)  # 1/(s+1) + 0.5: peak 1.5 at 0 rad/s
    assert float(hj.hinf_info(sys).gamma) == pytest.approx(1.5, rel=1e-12)
    assert float(hj.hinfnorm(sys)[0]) == pytest.approx(1.5, rel=1e-12)
    assert float(hj.hinf_info(-np.eye(1), np.ones((1, 1)), np.ones((1, 1))).gamma) == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="discrete-time"):
        hj.hinf_info(control.ss(0.5, 1.0, 1.0, 0.0, 0.1))
