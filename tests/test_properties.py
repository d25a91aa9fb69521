"""Property-based tests (hypothesis): the Plant constructor and the certified H-infinity norm.

(a) ``hj.Plant`` over random shapes and entries of magnitude 1e-8 .. 1e8, with
    occasional inconsistent shapes, empty channels, NaN/Inf and complex entries:
    valid data gives a plant whose blocks equal the input, invalid data raises
    :class:`hj.InvalidPlantError`, nothing else ever happens.
(b) ``hj.hinf_info`` / ``hj.hinfnorm`` on random stable systems (generic, with
    poles within 1e-8 .. 1e-2 of the imaginary axis, with repeated or defective
    eigenvalues), badly scaled by exact powers of two (frequency, gains,
    states): a certified value agrees with the AB13DD/sweep reference of
    ``tests/reference.py`` to 1e-7 relative and is never below the sweep's lower
    bound; an uncertified one makes ``hj.hinfnorm`` raise.

Derandomized, so every run (and CI) checks the same examples.
"""

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import hifoojax as hj
from reference import ab13dd, single_threaded_blas, sweep_lower_bound

pytest.importorskip("slycot")

AGREE_RTOL = 1e-7  # certified value vs the AB13DD / sweep reference
SWEEP_RTOL = 1e-9  # a certified value may sit below a sweep sample only by evaluation round-off
PROFILE = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------
# (a) the Plant constructor
# ---------------------------------------------------------------------------

BLOCKS = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")


def magnitudes():
    """Zero or +-m 10^e with e in [-8, 8]: entries spanning 16 orders of magnitude."""
    scaled = st.builds(lambda s, m, e: s * m * 10.0**e, st.sampled_from([-1.0, 1.0]),
                       st.floats(1.0, 9.99), st.integers(-8, 7))
    return st.one_of(st.just(0.0), scaled)


def block_shapes(n, nw, nu, nz, ny):
    """The shape each block must have for these sizes."""
    return {"A": (n, n), "B1": (n, nw), "B2": (n, nu), "C1": (nz, n), "C2": (ny, n),
            "D11": (nz, nw), "D12": (nz, nu), "D21": (ny, nw), "D22": (ny, nu)}


def shapes_are_consistent(kwargs) -> bool:
    """Whether the given blocks (None: omitted) fit one set of sizes, all at least 1 (A, B1, B2, C1, C2 are
    always given, so they fix the sizes).  A grown block can still fit: C1 and D11 both one row longer,
    or B1 one column wider with D11 and D21 omitted, describe a valid plant."""
    n = kwargs["A"].shape[0]
    dims = (n, kwargs["B1"].shape[1], kwargs["B2"].shape[1], kwargs["C1"].shape[0], kwargs["C2"].shape[0])
    expected = block_shapes(*dims)
    return min(dims) >= 1 and all(kwargs[name] is None or kwargs[name].shape == expected[name] for name in BLOCKS)


@st.composite
def plant_data(draw):
    """``(kwargs for hj.Plant, expected_valid)``: blocks with occasional defects, and whether the data is valid."""
    dims = [draw(st.integers(0, 5))] + [draw(st.integers(0, 3)) for _ in range(4)]
    shapes = block_shapes(*dims)
    kwargs = {}
    for name in BLOCKS:
        shape = shapes[name]
        if name.startswith("D") and draw(st.booleans()):
            kwargs[name] = None  # omitted feedthrough: zeros
            continue
        if draw(st.integers(0, 14)) == 0:  # a wrong dimension
            axis = draw(st.integers(0, 1))
            shape = tuple(s + 1 if i == axis else s for i, s in enumerate(shape))
        kwargs[name] = draw(hnp.arrays(np.float64, shape, elements=magnitudes()))
    valid = shapes_are_consistent(kwargs)
    defect = draw(st.sampled_from(["none"] * 6 + ["nan", "inf", "-inf", "complex"]))
    carriers = [k for k, v in kwargs.items() if v is not None and v.size]
    if defect != "none" and carriers:
        name = draw(st.sampled_from(carriers))
        flat = kwargs[name].astype(complex if defect == "complex" else float).ravel()
        i = draw(st.integers(0, flat.size - 1))
        flat[i] = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf}.get(defect, flat[i] + 1e-3j)
        kwargs[name] = flat.reshape(kwargs[name].shape)
        valid = False
    return kwargs, valid


@settings(max_examples=200, **PROFILE)
@given(plant_data())
def test_plant_constructor_builds_exactly_the_input_or_raises_invalid_plant(data):
    kwargs, valid = data
    try:
        P = hj.Plant(**kwargs)
    except hj.InvalidPlantError:
        assert not valid, "valid data was rejected"
        return
    assert valid, "invalid data was accepted"
    for name in BLOCKS:
        given_block = kwargs[name]
        expected = np.zeros(getattr(P, name).shape) if given_block is None else given_block
        got = getattr(P, name)
        assert got.dtype == np.float64 and np.array_equal(got, expected), name
    n, nw, nu, nz, ny = P.dims
    assert block_shapes(n, nw, nu, nz, ny) == {k: getattr(P, k).shape for k in BLOCKS}


# ---------------------------------------------------------------------------
# (b) hinfnorm against AB13DD and a dense sweep
# ---------------------------------------------------------------------------

#: (states, inputs, outputs); 20 states exercise the Hessenberg frequency responses (dense up to 16).
DENSE_SHAPES = [(3, 1, 1), (8, 2, 2)]
HESSENBERG_SHAPES = [(20, 2, 3)]
SHAPES = DENSE_SHAPES + HESSENBERG_SHAPES
_info = jax.jit(lambda A, B, C, D: tuple(hj.hinf_info(A, B, C, D))[:4])


def _similarity(rng, n, spread):
    """A random well-conditioned similarity (cond about ``spread``)."""
    U, _, Vt = np.linalg.svd(rng.standard_normal((n, n)))
    return U @ np.diag(np.geomspace(1.0, spread, n)) @ Vt


def _stable_random(rng, n):
    A = rng.standard_normal((n, n))
    return A - (np.linalg.eigvals(A).real.max() + rng.uniform(0.05, 1.0)) * np.eye(n)


def state_matrix(rng, n, kind, distance_exp):
    """A Hurwitz ``A`` of one of the hard kinds.

    ``near_axis``: a pair ``-d w +- j w`` with ``d = 10^-distance_exp`` (down to 1e-8) in a random
    stable background; ``defective``: Jordan blocks of size up to 4 for one or two real eigenvalues;
    ``repeated``: a diagonalizable matrix with each eigenvalue repeated; ``generic``: a shifted
    Gaussian matrix.  All but ``generic`` are mixed by a well-conditioned similarity.
    """
    if kind == "generic":
        return _stable_random(rng, n)
    if kind == "near_axis":
        w = 10.0 ** rng.uniform(-1, 2)
        d = 10.0**-distance_exp
        A = np.zeros((n, n))  # block triangular: eigenvalues are the pair's and the background's
        A[:2, :2] = [[-d * w, w], [-w, -d * w]]
        if n > 2:
            A[2:, 2:] = _stable_random(rng, n - 2)
            A[2:, :2] = 0.1 * rng.standard_normal((n - 2, 2))
    elif kind == "defective":
        A = np.zeros((n, n))
        lams = -10.0 ** rng.uniform(-1, 1, size=2)
        start = 0
        while start < n:
            size = min(int(rng.integers(2, 5)), n - start)
            lam = lams[(start // 2) % 2]
            A[start:start + size, start:start + size] = lam * np.eye(size) + np.diag(np.ones(size - 1), 1)
            start += size
    else:  # repeated
        lams = -10.0 ** rng.uniform(-1, 1, size=max(1, n // 2))
        A = np.diag(np.resize(np.repeat(lams, 2), n))
    S = _similarity(rng, n, 10.0)
    return S @ A @ np.linalg.inv(S)


@st.composite
def stable_systems(draw, kind, shapes=tuple(SHAPES)):
    """A stable system of ``kind`` and a badly scaled copy (exact powers of two: frequency, gains, states).

    Returns ``(scaled, base, gain)``: ``scaled`` and ``base`` are ``(A, B, C, D)`` tuples with
    ``||scaled||_inf = gain * ||base||_inf`` exactly, and every scaled entry is a power-of-two
    multiple (2^-13 .. 2^13 per factor, magnitudes 1e-8 .. 1e8 overall) of a base entry.
    """
    n, m, p = draw(st.sampled_from(shapes))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    A = state_matrix(rng, n, kind, draw(st.integers(2, 8)))
    B, C = rng.standard_normal((n, m)), rng.standard_normal((p, n))
    D = rng.standard_normal((p, m)) if draw(st.booleans()) else np.zeros((p, m))
    f = 2.0 ** draw(st.integers(-13, 13))  # frequency axis: T(s) -> T(s / f)
    b, c = 2.0 ** draw(st.integers(-13, 13)), 2.0 ** draw(st.integers(-13, 13))  # input and output gains
    T = 2.0 ** rng.integers(-draw(st.integers(0, 10)), draw(st.integers(0, 10)) + 1, size=n)  # state scaling
    scaled = (f * (T[:, None] * A / T[None, :]), f * b * (T[:, None] * B), c * (C / T[None, :]), (b * c) * D)
    return scaled, (A, B, C, D), b * c


def reference(A, B, C, D):
    """``(reference norm, sweep lower bound, float64 evaluation tolerance)`` of a well-scaled system.

    The reference is the largest of AB13DD (with and without equilibration) and the refined sweep.
    Near a pole at distance ``d`` from the axis any float64 evaluation of ``T(j w)`` (AB13DD's, the
    sweep's, hinfnorm's) has a relative error of about ``eps cond(j w I - A)``, ``~ eps ||A|| / d``;
    comparisons allow ten times that (it matters only for ``d`` below about 1e-7 ``||A||``).
    """
    with single_threaded_blas():  # thousands of tiny LAPACK calls
        lb, w_lb = sweep_lower_bound(A, B, C, D)
        (eq, w_eq), (plain, _) = ab13dd(A, B, C, D, True), ab13dd(A, B, C, D, False)
    ref = max(eq, plain, lb)
    w_peak = w_lb if lb >= max(eq, plain) else w_eq
    kappa = np.linalg.cond(1j * w_peak * np.eye(A.shape[0]) - A) if np.isfinite(w_peak) else 1.0
    return ref, lb, 10 * np.finfo(float).eps * kappa


def check_against_reference(scaled, base, gain):
    """The property: certified and within 1e-7 of the reference and above the sweep, or uncertified and raising."""
    A, B, C, D = scaled
    gamma, omega, stable, certified = (np.asarray(v) for v in _info(A, B, C, D))
    assert bool(stable), "a Hurwitz system was reported unstable"
    if not bool(certified):
        with pytest.raises(hj.NormNotCertifiedError):
            hj.hinfnorm(A, B, C, D)
        return
    ref, lb, eval_tol = reference(*base)
    ref, lb, g = gain * ref, gain * lb, float(gamma)
    assert g >= lb * (1 - max(SWEEP_RTOL, eval_tol)), f"certified {g!r} below the sweep's {lb!r} (peak claimed at {omega})"
    tol = max(AGREE_RTOL, eval_tol)
    assert abs(g - ref) <= tol * ref, f"certified {g!r} vs reference {ref!r} (rel {abs(g - ref) / ref:.2e} > {tol:.1e})"


@settings(max_examples=40, **PROFILE)
@given(stable_systems("generic"))
def test_hinfnorm_generic_scaled_systems(system):
    check_against_reference(*system)


@settings(max_examples=40, **PROFILE)
@given(stable_systems("near_axis"))
def test_hinfnorm_poles_near_the_imaginary_axis(system):
    """All shapes, including above 16 states (Hessenberg responses on the balanced realization)."""
    check_against_reference(*system)


@settings(max_examples=30, **PROFILE)
@given(stable_systems("near_axis", DENSE_SHAPES))
def test_hinfnorm_poles_near_the_imaginary_axis_dense_responses(system):
    """The same property for systems of at most 16 states (dense frequency responses), which must hold now."""
    check_against_reference(*system)


def test_state_scaled_resonance_reproducer():
    """The minimal example hypothesis found (n=20, seed 292, damping 1e-4, states scaled by 2^-7 .. 2^10).

    It was certified 1e-9 .. 7.5e-7 below the true norm before hinf balanced the realization.
    """
    rng = np.random.default_rng(292)
    A = state_matrix(rng, 20, "near_axis", 4)
    B, C, D = rng.standard_normal((20, 2)), rng.standard_normal((3, 20)), np.zeros((3, 2))
    T = 2.0 ** rng.integers(-7, 11, size=20)
    scaled = (T[:, None] * A / T[None, :], T[:, None] * B, C / T[None, :], D)
    check_against_reference(scaled, (A, B, C, D), 1.0)


@settings(max_examples=30, **PROFILE)
@given(stable_systems("defective"))
def test_hinfnorm_defective_eigenvalues(system):
    check_against_reference(*system)


@settings(max_examples=30, **PROFILE)
@given(stable_systems("repeated"))
def test_hinfnorm_repeated_eigenvalues(system):
    check_against_reference(*system)
