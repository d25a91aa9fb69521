import numpy as np
import pytest

import hifoojax as hj


def _blocks(n=3, nw=2, nu=1, nz=2, ny=1, seed=0):
    r = np.random.default_rng(seed)
    return dict(
        A=r.standard_normal((n, n)), B1=r.standard_normal((n, nw)), B2=r.standard_normal((n, nu)),
        C1=r.standard_normal((nz, n)), C2=r.standard_normal((ny, n)), D11=r.standard_normal((nz, nw)),
        D12=r.standard_normal((nz, nu)), D21=r.standard_normal((ny, nw)),
    )


def test_plant_dims_and_default_d22():
    P = hj.Plant(**_blocks())
    assert P.dims == (3, 2, 1, 2, 1)
    assert P.D22.shape == (1, 1) and not P.has_d22


@pytest.mark.parametrize(
    "block, bad, message",
    [
        ("A", np.zeros((3, 2)), "A: has shape (3, 2), expected (3, 3)"),
        ("B1", np.zeros((2, 2)), "B1: has shape (2, 2), expected (3, k)"),
        ("C2", np.zeros((1, 4)), "C2: has shape (1, 4), expected (k, 3)"),
        ("D12", np.zeros((2, 2)), "D12: has shape (2, 2), expected (2, 1)"),
        ("D21", np.zeros((3, 2)), "D21: has shape (3, 2), expected (1, 2)"),
    ],
)
def test_plant_shape_errors_name_the_block(block, bad, message):
    b = _blocks()
    b[block] = bad
    with pytest.raises(hj.InvalidPlantError) as exc:
        hj.Plant(**b)
    assert message in str(exc.value)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_plant_rejects_non_finite(value):
    b = _blocks()
    b["A"] = b["A"].copy()
    b["A"][1, 2] = value
    with pytest.raises(hj.InvalidPlantError, match=r"A: entry \(1, 2\)"):
        hj.Plant(**b)


def test_plant_rejects_complex_and_empty_channels():
    b = _blocks()
    b["B2"] = b["B2"] + 1j
    with pytest.raises(hj.InvalidPlantError, match="complex"):
        hj.Plant(**b)
    b = _blocks()
    b["B2"] = np.zeros((3, 0))
    b["D12"] = np.zeros((2, 0))
    with pytest.raises(hj.InvalidPlantError, match="no control input"):
        hj.Plant(**b)
    b = _blocks()
    b["C2"] = np.zeros((0, 3))
    b["D21"] = np.zeros((0, 2))
    with pytest.raises(hj.InvalidPlantError, match="no measured output"):
        hj.Plant(**b)


def test_statespace_round_trip_uses_hinfsyn_partition():
    control = pytest.importorskip("control")
    b = _blocks(n=4, nw=2, nu=2, nz=3, ny=2)
    P = hj.Plant(**b, D22=np.arange(4.0).reshape(2, 2))
    sys = P.to_statespace()
    assert isinstance(sys, control.StateSpace)
    Q = hj.Plant.from_statespace(sys, nmeas=2, ncon=2)
    assert Q == P
    with pytest.raises(hj.InvalidPlantError, match="nmeas"):
        hj.Plant.from_statespace(sys, nmeas=5, ncon=1)


def test_compleib_library_ships_all_plants():
    names = hj.compleib_names()
    assert len(names) == 149
    sizes = hj.plant_sizes()
    for name in ("AC8", "HE1", "REA2", "AC10", "BDT2", "HF1", "CM4"):
        P = hj.compleib(name.lower())
        s = sizes[name]
        assert P.dims == (s["nx"], s["nw"], s["nu"], s["nz"], s["ny"])
    assert hj.load_plant("ENNS").dims == (8, 2, 1, 2, 1)


def test_compleib_unknown_name_suggests_close_names():
    with pytest.raises(KeyError, match="AC8"):
        hj.compleib("AC88")


def test_load_plant_from_npz_and_mat(tmp_path):
    from scipy.io import savemat

    b = _blocks()
    np.savez(tmp_path / "p.npz", A=b["A"], B1=b["B1"], B=b["B2"], C1=b["C1"], C=b["C2"],
             D11=b["D11"], D12=b["D12"], D21=b["D21"])
    savemat(tmp_path / "p.mat", {k: v for k, v in b.items()})
    P1 = hj.load_plant(tmp_path / "p.npz")
    P2 = hj.load_plant(str(tmp_path / "p.mat"))
    assert P1 == P2 == hj.Plant(**b)


def test_load_mat_reads_only_the_plant_blocks(tmp_path):
    """Other variables of a .mat file (a note, a struct) are ignored; a sparse block is read densely."""
    import scipy.sparse
    from scipy.io import savemat

    b = _blocks()
    savemat(tmp_path / "p.mat", {**b, "A": scipy.sparse.csc_matrix(b["A"]), "note": "designed by me",
                                 "meta": {"author": "me", "rev": 3.0}})
    assert hj.load_plant(tmp_path / "p.mat") == hj.Plant(**b)


def test_complex_data_is_rejected_on_every_path(tmp_path):
    """Complex blocks are refused with a message naming the block, not cut to their real part."""
    from scipy.io import savemat

    b = _blocks()
    bad = {**b, "A": b["A"] + 1j * np.eye(b["A"].shape[0])}
    savemat(tmp_path / "c.mat", bad)
    np.savez(tmp_path / "c.npz", **bad)
    for path in (tmp_path / "c.mat", tmp_path / "c.npz"):
        with pytest.raises(hj.InvalidPlantError, match="A: has complex entries"):
            hj.load_plant(path)

    class System:  # "any object with A, B, C, D"
        A = bad["A"]
        B = np.hstack([b["B1"], b["B2"]])
        C = np.vstack([b["C1"], b["C2"]])
        D = np.block([[b["D11"], b["D12"]], [b["D21"], np.zeros((b["C2"].shape[0], b["B2"].shape[1]))]])

    with pytest.raises(hj.InvalidPlantError, match="A: has complex entries"):
        hj.Plant.from_statespace(System(), b["C2"].shape[0], b["B2"].shape[1])


def test_from_statespace_names_what_is_missing():
    control = pytest.importorskip("control")
    with pytest.raises(hj.InvalidPlantError, match="TransferFunction has no A, B, C, D.*control.ss"):
        hj.Plant.from_statespace(control.tf([1.0], [1.0, 1.0]), 1, 1)
