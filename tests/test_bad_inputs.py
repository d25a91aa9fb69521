"""Bad input gets a specific error that names the problem, never a wrong answer.

One test per case, for ``hj.Plant``, ``hj.Controller`` / ``hj.Structure`` /
``hj.Parameterization``, ``hj.closed_loop``, ``hj.hinfnorm`` and ``hj.hifoo``.
Every ``hj.hifoo`` case here must fail before any optimization starts.
Known gaps in code owned elsewhere are strict xfails with the reason.
"""

import jax
import numpy as np
import pytest

import hifoojax as hj
from reference import random_stable_system

NAN = np.nan


def blocks(n=3, nw=2, nu=1, nz=2, ny=1, seed=0):
    """Random well-formed plant blocks (A stable) as a dict of keyword arguments for ``hj.Plant``."""
    r = np.random.default_rng(seed)
    A = r.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + 1.0) * np.eye(n)
    return dict(
        A=A, B1=r.standard_normal((n, nw)), B2=r.standard_normal((n, nu)),
        C1=r.standard_normal((nz, n)), C2=r.standard_normal((ny, n)), D11=r.standard_normal((nz, nw)),
        D12=r.standard_normal((nz, nu)), D21=r.standard_normal((ny, nw)),
    )


def with_block(name, value, **sizes):
    b = blocks(**sizes)
    b[name] = value
    return b


def stable_abcd(seed=0, n=4, m=2, p=2):
    """A random stable ``(A, B, C, D)`` with a nonzero ``D``."""
    return random_stable_system(np.random.default_rng(seed), n, m, p, with_d=True, resonance=False)


# ---------------------------------------------------------------------------
# hj.Plant
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["A", "B1", "B2", "C1", "C2"])
def test_plant_required_block_missing(name):
    with pytest.raises(hj.InvalidPlantError, match=f"^{name}: is required.*only the D blocks may be omitted"):
        hj.Plant(**with_block(name, None))


def test_plant_non_square_a():
    with pytest.raises(hj.InvalidPlantError, match=r"A: has shape \(3, 2\), expected \(3, 3\)"):
        hj.Plant(**with_block("A", np.zeros((3, 2))))


def test_plant_input_matrix_rows_inconsistent_with_a():
    with pytest.raises(hj.InvalidPlantError, match=r"B2: has shape \(4, 1\), expected \(3, k\)"):
        hj.Plant(**with_block("B2", np.ones((4, 1))))


def test_plant_output_matrix_columns_inconsistent_with_a():
    with pytest.raises(hj.InvalidPlantError, match=r"C1: has shape \(2, 2\), expected \(k, 3\)"):
        hj.Plant(**with_block("C1", np.ones((2, 2))))


def test_plant_feedthrough_shape_inconsistent():
    with pytest.raises(hj.InvalidPlantError, match=r"D21: has shape \(2, 2\), expected \(1, 2\)"):
        hj.Plant(**with_block("D21", np.ones((2, 2))))


def test_plant_d22_shape_inconsistent():
    with pytest.raises(hj.InvalidPlantError, match=r"D22: has shape \(1, 2\), expected \(1, 1\)"):
        hj.Plant(**blocks(), D22=np.ones((1, 2)))


def test_plant_one_dimensional_block():
    with pytest.raises(hj.InvalidPlantError, match="B2: expected a 2-D matrix, got a 1-D array"):
        hj.Plant(**with_block("B2", np.ones(3)))


def test_plant_nan_entry():
    b = blocks()
    b["C2"][0, 1] = NAN
    with pytest.raises(hj.InvalidPlantError, match=r"C2: entry \(0, 1\) is nan"):
        hj.Plant(**b)


def test_plant_inf_entry():
    b = blocks()
    b["D11"][1, 0] = -np.inf
    with pytest.raises(hj.InvalidPlantError, match=r"D11: entry \(1, 0\) is -inf"):
        hj.Plant(**b)


def test_plant_complex_entries():
    b = blocks()
    with pytest.raises(hj.InvalidPlantError, match="A: has complex entries"):
        hj.Plant(**{**b, "A": b["A"] + 1e-3j})


def test_plant_non_numeric_entries():
    with pytest.raises(hj.InvalidPlantError, match="A: expected a real numeric matrix, got dtype <U"):
        hj.Plant(**with_block("A", np.array([["1", "0", "0"], ["0", "1", "0"], ["0", "0", "1"]])))


def test_plant_ragged_rows():
    with pytest.raises(hj.InvalidPlantError, match="B1: cannot be converted|B1: expected a numeric matrix"):
        hj.Plant(**with_block("B1", [[1.0, 2.0], [3.0], [4.0, 5.0]]))


def test_plant_empty_control_channel():
    b = with_block("B2", np.zeros((3, 0)))
    b["D12"] = np.zeros((2, 0))
    with pytest.raises(hj.InvalidPlantError, match="no control input"):
        hj.Plant(**b)


def test_plant_empty_measurement_channel():
    b = with_block("C2", np.zeros((0, 3)))
    b["D21"] = np.zeros((0, 2))
    with pytest.raises(hj.InvalidPlantError, match="no measured output"):
        hj.Plant(**b)


def test_plant_without_states():
    with pytest.raises(hj.InvalidPlantError, match="no states"):
        hj.Plant(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((0, 1)), np.zeros((2, 0)), np.zeros((1, 0)))


def test_plant_keeps_its_own_copy_of_the_data():
    """Mutating the caller's array after construction cannot smuggle a NaN past the checks."""
    b = blocks()
    P = hj.Plant(**b)
    b["A"][0, 0] = NAN
    assert np.all(np.isfinite(P.A))


def test_plant_from_statespace_without_control_channel():
    control = pytest.importorskip("control")
    b = blocks()
    sys = control.ss(b["A"], np.hstack([b["B1"], b["B2"]]), np.vstack([b["C1"], b["C2"]]), np.zeros((3, 3)))
    with pytest.raises(hj.InvalidPlantError, match=r"ncon=0 must be an integer with 0 < ncon < 3"):
        hj.Plant.from_statespace(sys, nmeas=1, ncon=0)


def test_plant_from_discrete_statespace():
    control = pytest.importorskip("control")
    b = blocks()
    sys = control.ss(0.5 * np.eye(3), np.hstack([b["B1"], b["B2"]]), np.vstack([b["C1"], b["C2"]]),
                     np.zeros((3, 3)), 0.1)
    with pytest.raises(hj.InvalidPlantError, match="discrete-time"):
        hj.Plant.from_statespace(sys, nmeas=1, ncon=1)


# ---------------------------------------------------------------------------
# hj.Controller, hj.Structure, hj.Parameterization
# ---------------------------------------------------------------------------


def test_controller_non_square_ak():
    with pytest.raises(hj.InvalidControllerError, match=r"Ak: has shape \(2, 3\), expected \(2, 2\) \(Ak must be square\)"):
        hj.Controller(np.ones((2, 3)), np.ones((2, 1)), np.ones((1, 2)), np.ones((1, 1)))


def test_controller_bk_rows_differ_from_order():
    with pytest.raises(hj.InvalidControllerError, match=r"Bk: has shape \(3, 1\), expected \(2, 1\)"):
        hj.Controller(-np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.ones((1, 1)))


def test_controller_ck_columns_differ_from_order():
    with pytest.raises(hj.InvalidControllerError, match=r"Ck: has shape \(1, 3\), expected \(1, 2\)"):
        hj.Controller(-np.eye(2), np.ones((2, 1)), np.ones((1, 3)), np.ones((1, 1)))


def test_controller_nan_entry():
    with pytest.raises(hj.InvalidControllerError, match=r"Dk: entry \(0, 1\) is nan"):
        hj.Controller.static([[1.0, NAN]])


def test_controller_complex_entries():
    with pytest.raises(hj.InvalidControllerError, match="Ak: has complex entries"):
        hj.Controller(np.array([[-1 + 1j]]), np.ones((1, 1)), np.ones((1, 1)), np.ones((1, 1)))


@pytest.mark.parametrize("order", [-1, 1.5, 2.0, True, "2"])
def test_parameterization_bad_order(order):
    with pytest.raises(hj.InvalidControllerError, match=f"order must be a non-negative integer, got {order!r}"):
        hj.Parameterization(order, 1, 1)


def test_controller_zeros_negative_order():
    with pytest.raises(hj.InvalidControllerError, match="order must be a non-negative integer, got -2"):
        hj.Controller.zeros(-2, 1, 1)


def test_structure_shape_does_not_match_order():
    s = hj.Structure(Ak=np.full((1, 1), NAN))
    with pytest.raises(hj.InvalidControllerError, match=r"Structure.Ak: has shape \(1, 1\), expected \(2, 2\) for order 2"):
        hj.Parameterization(2, 1, 1, s)


def test_structure_inf_entry():
    with pytest.raises(hj.InvalidControllerError, match=r"Structure.Dk: entry \(0, 1\) is inf"):
        hj.Structure(Dk=[[NAN, np.inf]])


def test_structure_complex_entry():
    with pytest.raises(hj.InvalidControllerError, match="Structure.Dk: has complex entries"):
        hj.Structure(Dk=[[1 + 2j]])


def test_structure_non_numeric_entry():
    with pytest.raises(hj.InvalidControllerError, match="Structure.Bk: expected a real numeric matrix"):
        hj.Structure(Bk=[["free"]])


def test_structure_of_the_wrong_type():
    with pytest.raises(hj.InvalidControllerError, match="structure must be an hj.Structure"):
        hj.Parameterization(0, 1, 1, structure={"Dk": None})


def test_structure_without_free_entries():
    with pytest.raises(hj.InvalidControllerError, match="no free controller entry"):
        hj.Parameterization(0, 1, 2, hj.Structure(Dk=[[0.0, 1.0]]))


def test_vector_of_the_wrong_length():
    par = hj.Parameterization(1, 2, 1)
    with pytest.raises(hj.InvalidControllerError, match=r"x: has shape \(5,\), expected \(6,\)"):
        par.to_controller(np.ones(5))


def test_controller_violating_fixed_entries():
    par = hj.Parameterization(0, 1, 2, hj.Structure(Dk=[[NAN, 0.0]]))
    with pytest.raises(hj.InvalidControllerError, match="fixed entries of the structure"):
        par.to_vector(hj.Controller.static([[1.0, 2.0]]))


# ---------------------------------------------------------------------------
# hj.closed_loop
# ---------------------------------------------------------------------------


def test_closed_loop_controller_size_does_not_fit_plant():
    P = hj.Plant(**blocks(nu=1, ny=1))
    with pytest.raises(hj.InvalidControllerError, match=r"Dk: has shape \(1, 2\), expected \(1, 1\)"):
        hj.closed_loop(P, hj.Controller.static(np.ones((1, 2))))


def test_closed_loop_ill_posed():
    """``I - Dk D22`` singular: the algebraic loop has no solution."""
    P = hj.Plant(**blocks(nu=2, ny=2), D22=np.array([[1.0, 0.0], [0.0, 2.0]]))
    Dk = np.array([[1.0, 0.0], [0.0, 0.25]])  # I - Dk D22 = diag(0, 0.5)
    with pytest.raises(hj.IllPosedLoopError, match="ill-posed: I - Dk D22 has condition number"):
        hj.closed_loop(P, hj.Controller.static(Dk))


def test_closed_loop_plant_of_the_wrong_type():
    with pytest.raises(hj.InvalidPlantError, match="plant must be an hj.Plant, got tuple"):
        hj.closed_loop(tuple(blocks().values()), hj.Controller.static([[1.0]]))


def test_closed_loop_controller_of_the_wrong_type():
    with pytest.raises(hj.InvalidControllerError, match="controller must be an hj.Controller, got ndarray"):
        hj.closed_loop(hj.Plant(**blocks()), np.ones((1, 1)))


def test_closed_loop_nan_controller_from_a_vector():
    """A NaN vector bypasses the Controller constructor; closed_loop still names the bad entry."""
    P = hj.Plant(**blocks())
    K = hj.Parameterization(1, 1, 1).to_controller(np.array([-1.0, 1.0, NAN, 0.5]))
    with pytest.raises(hj.InvalidControllerError, match=r"Ck: entry \(0, 0\) is nan"):
        hj.closed_loop(P, K)


def test_closed_loop_internally_inconsistent_controller():
    """Blocks assembled without the constructor (pytree unflatten) are still checked against each other."""
    P = hj.Plant(**blocks())
    K = hj.Controller.tree_unflatten(None, [-np.eye(2), np.ones((1, 1)), np.ones((1, 2)), np.ones((1, 1))])
    with pytest.raises(hj.InvalidControllerError, match=r"Bk: has shape \(1, 1\), expected \(2, 1\)"):
        hj.closed_loop(P, K)


# ---------------------------------------------------------------------------
# hj.hinfnorm
# ---------------------------------------------------------------------------


def test_hinfnorm_non_square_a():
    A, B, C, D = stable_abcd()
    with pytest.raises(ValueError, match=r"A: has shape \(4, 3\), expected \(4, 4\)"):
        hj.hinfnorm(A[:, :3], B, C, D)


def test_hinfnorm_b_rows_inconsistent():
    A, B, C, D = stable_abcd()
    with pytest.raises(ValueError, match=r"B: has shape \(3, 2\), expected \(4, m\)"):
        hj.hinfnorm(A, B[:3], C, D)


def test_hinfnorm_c_columns_inconsistent():
    A, B, C, D = stable_abcd()
    with pytest.raises(ValueError, match=r"C: has shape \(2, 5\), expected \(p, 4\)"):
        hj.hinfnorm(A, B, np.hstack([C, C[:, :1]]), D)


def test_hinfnorm_d_shape_inconsistent():
    A, B, C, D = stable_abcd()
    with pytest.raises(ValueError, match=r"D: has shape \(2, 3\), expected \(2, 2\)"):
        hj.hinfnorm(A, B, C, np.ones((2, 3)))


def test_hinfnorm_nan_entry():
    A, B, C, D = stable_abcd()
    B[2, 1] = NAN
    with pytest.raises(ValueError, match=r"B: entry \(2, 1\) is nan"):
        hj.hinfnorm(A, B, C, D)


def test_hinfnorm_inf_entry():
    A, B, C, D = stable_abcd()
    A[0, 3] = np.inf
    with pytest.raises(ValueError, match=r"A: entry \(0, 3\) is inf"):
        hj.hinfnorm(A, B, C, D)


def test_hinfnorm_complex_entries():
    A, B, C, D = stable_abcd()
    with pytest.raises(ValueError, match="C: has complex entries"):
        hj.hinfnorm(A, B, C + 1j, D)


def test_hinfnorm_without_states_is_the_static_gain():
    D = np.array([[3.0, 4.0], [0.0, 0.0]])  # sigma_max = 5
    gamma, omega = hj.hinfnorm(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), D)
    assert float(gamma) == pytest.approx(5.0, rel=1e-15) and float(omega) == 0.0
    # differentiable in D: d sigma_max / dD = u v^T (top singular pair of D: u = e1, v = (3, 4) / 5)
    grad = jax.grad(lambda M: hj.hinfnorm(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), M)[0])(D)
    np.testing.assert_allclose(grad, [[0.6, 0.8], [0.0, 0.0]], atol=1e-15)
    info = hj.hinf_info(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), D)
    assert bool(info.certified) and bool(info.stable)
    control = pytest.importorskip("control")
    assert float(hj.hinfnorm(control.ss([], [], [], [[-2.0]]))[0]) == pytest.approx(2.0, rel=1e-15)
    with pytest.raises(ValueError, match="D: has shape"):
        hj.hinfnorm(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((2, 1)))


def test_hinfnorm_missing_matrices():
    with pytest.raises(TypeError, match="needs A, B, C"):
        hj.hinfnorm(-np.eye(2))


def test_hinfnorm_discrete_statespace():
    control = pytest.importorskip("control")
    with pytest.raises(ValueError, match="discrete-time"):
        hj.hinfnorm(control.ss(0.5, 1.0, 1.0, 0.0, 0.1))


def test_hinfnorm_empty_input_channel_is_the_zero_system():
    """No inputs: the transfer matrix is empty and its norm is 0, not garbage."""
    A, _, C, _ = stable_abcd()
    gamma, _ = hj.hinfnorm(A, np.zeros((4, 0)), C, np.zeros((2, 0)))
    assert float(gamma) == 0.0


def test_hinfnorm_unstable_is_inf_not_a_number():
    A, B, C, D = stable_abcd()
    A = A + (1.0 - np.linalg.eigvals(A).real.max()) * np.eye(4)  # abscissa +1
    gamma, _ = hj.hinfnorm(A, B, C, D)
    assert float(gamma) == np.inf


def test_hinfnorm_nan_tolerance():
    systems = [random_stable_system(np.random.default_rng(1), 8, 2, 2, with_d=bool(i % 2), resonance=(i % 3 == 0))
               for i in range(3)]
    with pytest.raises(ValueError, match="rtol"):
        hj.hinfnorm(*systems[2], rtol=float("nan"))


# ---------------------------------------------------------------------------
# hj.hifoo (every case fails before any optimization)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def he1():
    return hj.compleib("HE1")  # nu = 2, ny = 1


@pytest.mark.parametrize("order", [-1, np.int64(-3)])
def test_hifoo_negative_order(he1, order):
    with pytest.raises(hj.InvalidControllerError, match=f"order must be a non-negative integer, got {int(order)}"):
        hj.hifoo(he1, order=order)


@pytest.mark.parametrize("order", [1.5, 2.0, True, None])
def test_hifoo_non_integer_order(he1, order):
    with pytest.raises(hj.InvalidControllerError, match="order must be a non-negative integer"):
        hj.hifoo(he1, order=order)


def test_hifoo_structure_does_not_match_order(he1):
    s = hj.Structure(Ak=np.full((1, 1), NAN))
    with pytest.raises(hj.InvalidControllerError, match=r"Structure.Ak: has shape \(1, 1\), expected \(0, 0\) for order 0"):
        hj.hifoo(he1, order=0, structure=s)


def test_hifoo_structure_does_not_match_plant(he1):
    s = hj.Structure(Dk=np.full((1, 2), NAN))
    with pytest.raises(hj.InvalidControllerError, match=r"Structure.Dk: has shape \(1, 2\), expected \(2, 1\)"):
        hj.hifoo(he1, order=0, structure=s)


def test_hifoo_structure_of_the_wrong_type(he1):
    with pytest.raises(hj.InvalidControllerError, match="structure must be an hj.Structure"):
        hj.hifoo(he1, order=0, structure=np.full((2, 1), NAN))


def test_hifoo_init_of_the_wrong_shape(he1):
    with pytest.raises(hj.InvalidControllerError, match=r"init: Dk has shape \(1, 2\), expected \(2, 1\)"):
        hj.hifoo(he1, order=0, init=hj.Controller.static(np.ones((1, 2))))


def test_hifoo_init_of_a_higher_order(he1):
    K = hj.Controller(-np.eye(2), np.ones((2, 1)), np.ones((2, 2)), np.ones((2, 1)))
    with pytest.raises(hj.InvalidControllerError, match="init has order 2 > requested order 1"):
        hj.hifoo(he1, order=1, init=K)


def test_hifoo_init_that_is_not_a_controller(he1):
    with pytest.raises(hj.InvalidControllerError, match="init must be an hj.Controller, got ndarray"):
        hj.hifoo(he1, order=0, init=np.ones((2, 1)))


def test_hifoo_init_violating_the_structure(he1):
    s = hj.Structure(Dk=[[NAN], [0.0]])
    with pytest.raises(hj.InvalidControllerError, match="fixed entries of the structure"):
        hj.hifoo(he1, order=0, structure=s, init=hj.Controller.static([[1.0], [1.0]]))


def test_hifoo_init_with_ill_posed_loop():
    P = hj.Plant(**blocks(nu=1, ny=1), D22=[[2.0]])
    with pytest.raises(hj.IllPosedLoopError, match="I - Dk D22"):
        hj.hifoo(P, order=0, init=hj.Controller.static([[0.5]]))


def test_hifoo_nan_plant_via_statespace():
    control = pytest.importorskip("control")
    b = blocks()
    A = b["A"].copy()
    A[1, 1] = NAN
    sys = control.ss(A, np.hstack([b["B1"], b["B2"]]), np.vstack([b["C1"], b["C2"]]), np.zeros((3, 3)))
    with pytest.raises(hj.InvalidPlantError, match=r"A: entry \(1, 1\) is nan"):
        hj.hifoo((sys, 1, 1), order=0)


def test_hifoo_statespace_without_partition():
    control = pytest.importorskip("control")
    with pytest.raises(hj.InvalidPlantError, match=r"needs its partition: pass \(sys, nmeas, ncon\)"):
        hj.hifoo(control.ss(-1.0, 1.0, 1.0, 0.0), order=0)


def test_hifoo_unknown_plant_name():
    with pytest.raises(KeyError, match="unknown COMPleib plant 'AC88'; did you mean"):
        hj.hifoo("AC88", order=0)


@pytest.mark.parametrize("nrand", [0, -2, 2.0, True])
def test_hifoo_bad_number_of_starts(he1, nrand):
    with pytest.raises(ValueError, match="nrand must be a positive integer"):
        hj.hifoo(he1, order=0, nrand=nrand)


@pytest.mark.parametrize("limit", [0, -1.0, float("nan")])
def test_hifoo_bad_time_limit(he1, limit):
    with pytest.raises(ValueError, match="time_limit must be positive seconds"):
        hj.hifoo(he1, order=0, time_limit=limit)


def test_hifoo_unknown_option(he1):
    with pytest.raises(TypeError, match=r"unknown hifoo option\(s\): \['maxiter'\]"):
        hj.hifoo(he1, order=0, options={"maxiter": 10})


def test_hifoo_fractional_seed(he1):
    with pytest.raises(TypeError, match="seed must be an integer"):
        hj.hifoo(he1, order=0, seed=1.5)


def test_hifoo_missing_seed(he1):
    with pytest.raises((TypeError, ValueError), match="seed"):
        hj.hifoo(he1, order=0, seed=None)


def test_hifoo_negative_iteration_limit(he1):
    with pytest.raises(ValueError, match="maxit"):
        hj.hifoo(he1, order=0, options={"maxit": -5})


@pytest.mark.parametrize("options, message", [({"race_after": -1}, "race_after must be an integer >= 0"),
                                              ({"race_after": 1.5}, "race_after must be an integer >= 0"),
                                              ({"race_within": -0.1}, "race_within must be >= 0"),
                                              ({"gs_stall": -1}, "gs_stall must be an integer >= 0"),
                                              ({"gs_stall_rtol": float("nan")}, "gs_stall_rtol must be >= 0"),
                                              ({"stage2_margin": -1e-6}, "stage2_margin must be a finite number >= 0"),
                                              ({"stage2_margin": float("inf")}, "stage2_margin must be a finite")])
def test_hifoo_bad_race_options(he1, options, message):
    with pytest.raises(ValueError, match=message):
        hj.hifoo(he1, order=0, options=options)


def test_spectral_abscissa_of_lists_and_bad_shapes():
    assert float(hj.spectral_abscissa([[1.0, 0.0], [0.0, -2.0]])) == 1.0
    assert float(hj.spectral_abscissa(np.array([[0, 1], [-2, -3]]))) == pytest.approx(-1.0)  # (integers)
    with pytest.raises(hj.InvalidSystemError, match=r"A: has shape \(2, 3\), expected a square"):
        hj.spectral_abscissa(np.ones((2, 3)))
    with pytest.raises(hj.InvalidSystemError, match="A: has complex entries"):
        hj.spectral_abscissa(np.eye(2) * 1j)
    assert np.isinf(float(hj.spectral_abscissa([[np.nan]])))  # (documented: +inf, not an error)


def test_plant_arguments_that_are_not_plants():
    with pytest.raises(hj.InvalidPlantError, match="expected an hj.Plant, a bundled plant name"):
        hj.hifoo(3)
    with pytest.raises(hj.InvalidPlantError, match=r"got list"):
        hj.verify([hj.compleib("HE1").to_statespace(), 1], hj.Controller.static(np.zeros((2, 1))))
