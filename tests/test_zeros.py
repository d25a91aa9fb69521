"""Invariant zeros and left invertibility (hifoojax.systems.zeros) against SLICOT AB08ND and closed forms."""

import numpy as np
import pytest

import hifoojax as hj
from hifoojax.systems.zeros import is_minimum_phase, left_invertible_zeros
from reference import ab08nd_zeros

pytest.importorskip("slycot")


def _match(z1, z2, rtol):
    z1, z2 = list(z1), list(z2)
    assert len(z1) == len(z2)
    for a in z1:
        d = [abs(a - b) / max(1.0, abs(b)) for b in z2]
        k = int(np.argmin(d))
        assert d[k] < rtol, (a, z2)
        z2.pop(k)


def test_siso_closed_form():
    # (s + 2) / ((s + 1)(s + 3)(s + 4)) in a random state basis: one zero at -2, relative degree 2
    num, den = [1.0, 2.0], np.poly([-1.0, -3.0, -4.0])
    n = 3
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.eye(n)[:, :1]
    C = np.array([[0.0, 1.0, 2.0]])
    assert np.allclose(C[0, 1:], num)  # companion form: y = num(s) / den(s) u
    T = np.random.default_rng(0).standard_normal((n, n))
    zs = left_invertible_zeros(np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T, np.zeros((1, 1)))
    assert zs.left_invertible
    _match(zs.zeros, [-2.0], 1e-10)
    assert sum(zs.infinite_zero_orders) == 2  # states removed: the relative degree


def test_more_inputs_than_outputs_is_not_left_invertible():
    rng = np.random.default_rng(1)
    zs = left_invertible_zeros(rng.standard_normal((4, 4)), rng.standard_normal((4, 2)), rng.standard_normal((1, 4)),
                               np.zeros((1, 2)))
    assert not zs.left_invertible and zs.zeros is None


def test_input_not_seen_is_not_left_invertible():
    # two inputs acting on the state through the same column: the transfer has rank one
    rng = np.random.default_rng(2)
    b = rng.standard_normal((5, 1))
    zs = left_invertible_zeros(rng.standard_normal((5, 5)), np.hstack([b, 2 * b]), rng.standard_normal((3, 5)),
                               np.zeros((3, 2)))
    assert not zs.left_invertible


@pytest.mark.parametrize("seed", range(12))
def test_random_systems_match_ab08nd(seed):
    """Random tall systems (p >= m) with D = 0, D of lower rank, or D invertible; high relative degree by
    chains of integrators; AB08ND gives the normal rank and zeros."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 12)), int(rng.integers(1, 3))
    p = m + int(rng.integers(0, 3))
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    if seed % 3 == 1:  # a chain: the input enters the first state, the outputs read the last ones
        A = np.diag(np.ones(n - 1), -1) + 0.1 * rng.standard_normal((n, n))
        B = np.zeros((n, m))
        B[:m, :] = np.eye(m)
        C = np.zeros((p, n))
        C[:, -p:] = rng.standard_normal((p, p))
    D = np.zeros((p, m)) if seed % 3 != 2 else rng.standard_normal((p, m))
    if seed % 4 == 3:
        D[:, :1] = 0.0
    T = rng.standard_normal((n, n))
    A, B, C = np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C @ T
    rank, z_ref = ab08nd_zeros(A, B, C, D)
    zs = left_invertible_zeros(A, B, C, D)
    assert zs.left_invertible == (rank == m)
    if zs.left_invertible:
        _match(zs.zeros, z_ref, 1e-6)


@pytest.mark.parametrize("name, pair", [("BDT2", "w->y"), ("AC14", "u->z"), ("CSE1", "w->y"), ("TF3", "w->y"),
                                        ("HE1", "w->y"), ("REA2", "w->y")])
def test_compleib_pairs_match_ab08nd(name, pair):
    p = hj.compleib(name)
    B, C, D = (p.B1, p.C2, p.D21) if pair == "w->y" else (p.B2, p.C1, p.D12)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (p.A, B, C, D))
    rank, z_ref = ab08nd_zeros(A, B, C, D)
    zs = left_invertible_zeros(A, B, C, D)
    assert zs.left_invertible == (rank == B.shape[1])
    if zs.left_invertible:
        _match(zs.zeros, z_ref, 1e-6)


def test_bdt2_disturbance_channel_structure():
    """BDT2's two disturbances reach the four measurements with relative degrees 19 and 21, and no finite
    zeros: left invertible and (vacuously) minimum phase."""
    p = hj.compleib("BDT2")
    zs = left_invertible_zeros(p.A, p.B1, p.C2, p.D21)
    assert zs.left_invertible and zs.zeros.size == 0
    assert sum(zs.infinite_zero_orders) == p.nx
    assert is_minimum_phase(zs.zeros, p.A)


def test_minimum_phase_margin():
    A = -np.eye(2)
    assert is_minimum_phase(np.array([-1.0, -2.0 + 1j]), A)
    assert not is_minimum_phase(np.array([-1.0, 0.0]), A)
    assert not is_minimum_phase(np.array([1e-9j - 1e-12]), A)
    assert not is_minimum_phase(None, A)
