"""The command line: help, list, solve with --json/--plot (in a subprocess), exit codes, progress."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import hifoojax as hj
from hifoojax.cli import Progress, main, parse_orders

ENV = dict(os.environ, JAX_PLATFORMS="cpu")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(*args, timeout=600):
    """Run ``python -m hifoojax.cli ARGS`` as a user would; ``(returncode, stdout, stderr)``."""
    p = subprocess.run([sys.executable, "-m", "hifoojax.cli", *args], capture_output=True, text=True,
                       env=ENV, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def sweep_peak(A, B, C, D) -> float:
    """Largest singular value on a dense log grid plus the pole frequencies (a lower bound of the norm)."""
    poles = np.linalg.eigvals(A)
    mags = np.abs(poles)
    w = np.concatenate([np.geomspace(mags.min() / 100, mags.max() * 100, 3000), np.abs(poles.imag), [0.0]])
    n = A.shape[0]
    return max(np.linalg.norm(C @ np.linalg.solve(1j * wi * np.eye(n) - A, B) + D, 2) for wi in w)


def assert_png(path):
    assert os.path.isfile(path), path
    with open(path, "rb") as fh:
        assert fh.read(8) == PNG_MAGIC, f"{path} is not a PNG"
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] >= 300 and img.shape[1] >= 500, img.shape
    assert img[..., :3].std() > 0.05, "the image is blank"


@pytest.mark.parametrize("cmd", [[], ["list"], ["solve"], ["orders"], ["fullorder"]])
def test_help_for_every_subcommand(cmd, capsys):
    assert main([*cmd, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: hifoojax")
    if cmd == ["solve"]:
        for opt in ("--order", "--restarts", "--seed", "--time-limit", "--json", "--plot"):
            assert opt in out


def test_list_matches_plant_sizes(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    sizes = hj.plant_sizes()
    assert len(lines) == len(sizes) + 1  # header
    rows = {ln.split()[0]: [int(v) for v in ln.split()[1:]] for ln in lines[1:]}
    for name in ("AC8", "HE1", "ENNS", "REA2"):
        d = sizes[name]
        assert rows[name] == [d["nx"], d["nw"], d["nu"], d["nz"], d["ny"]]


def test_parse_orders():
    assert parse_orders("0-4") == [0, 1, 2, 3, 4]
    assert parse_orders("1,3,5-6") == [1, 3, 5, 6]
    for bad in ("3-1", "a", "1,1", "-1", ""):
        with pytest.raises(Exception):
            parse_orders(bad)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["solve", "NOSUCHPLANT"], "unknown COMPleib plant"),
        (["solve", "missing_plant_file.npz"], "does not exist"),
        (["solve", "HE1", "--restarts", "0"], "positive integer"),
        (["solve", "HE1", "--workers", "0"], "positive integer"),
        (["solve", "HE1", "--order", "-1"], "non-negative integer"),
        (["solve", "HE1", "--plot", "/no/such/dir/out.png"], "does not exist"),
        (["orders", "HE1", "--orders", "3-1"], "bad order list"),
        (["fullorder", "NOSUCHPLANT"], "unknown COMPleib plant"),
    ],
)
def test_bad_input_exits_2_with_reason(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err.splitlines()[-1]


def test_plant_files_that_are_not_plants_say_so(tmp_path, capsys):
    """A text file given a .npz name said "pickled (object) data ... allow_pickle", and a .txt file "unknown
    COMPleib plant"."""
    fake = tmp_path / "garbage.npz"
    fake.write_text("not an archive")
    txt = tmp_path / "plant.txt"
    txt.write_text("A = [1]")
    for path, needle in ((fake, "not a NumPy .npz archive"), (txt, "unsupported plant file type")):
        assert main(["solve", str(path), "--quiet"]) == 2
        assert needle in capsys.readouterr().err.strip().splitlines()[-1]


def test_python_dash_m_hifoojax_is_the_cli():
    p = subprocess.run([sys.executable, "-m", "hifoojax", "list"], capture_output=True, text=True, env=ENV, timeout=300)
    assert p.returncode == 0, p.stderr
    assert any(line.split()[:2] == ["AC8", "9"] for line in p.stdout.splitlines())


def test_fullorder_notes_instead_of_raw_warnings(tmp_path):
    """A tracking design whose gamma(eps) does not settle (see test_fullorder's upper-bound test): ``fullorder``
    says the optimum is not determined, folds the library's warning into a note (it printed a raw
    "cli.py:452: HifooWarning" line on stderr), and ``solve`` does not call the upper bound a bound."""
    f = tmp_path / "motor.npz"
    from hifoojax.cli import full_order_bound
    from reference import MOTOR_TRACKING, reference_hinf

    np.savez(f, **MOTOR_TRACKING)
    code, out, err = run_cli("fullorder", str(f))
    assert code == 0, err
    assert "note: full_order_hinf(motor): gamma(eps) had not settled" in out and "Warning" not in err
    at_most = float(out.split("not determined, at most")[1].split()[0])
    plant = hj.load_plant(str(f))
    with pytest.warns(hj.HifooWarning, match="had not settled"):
        controller = hj.full_order_hinf(plant).controller
    # the printed upper bound is the formed controller's norm (AB13DD / refined sweep); the lower one is 0.5:
    # D12's first row is 0, so the closed loop's feedthrough to z1 is D11's 0.5 for every controller
    ach = reference_hinf(*(np.asarray(M) for M in hj.closed_loop(plant, controller)))
    assert at_most == pytest.approx(ach, rel=1e-6)
    bound, note = full_order_bound(plant)
    lo, hi = (float(v) for v in note.split("lies in [")[1].split("]")[0].split(","))
    assert bound is None and note.startswith("not determined")
    assert lo == pytest.approx(0.5, rel=1e-12) and hi == pytest.approx(ach, rel=1e-6)


def test_bad_plant_name_subprocess_exit_2():
    rc, out, err = run_cli("solve", "NOSUCHPLANT")
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hifoojax: error: unknown COMPleib plant")


def test_not_stabilizable_exits_1(tmp_path, capsys):
    """x1' = x1 is unreachable from u: no controller can stabilize; the CLI says so and exits 1."""
    f = tmp_path / "unstab.npz"
    np.savez(f, A=np.diag([1.0, -1.0]), B1=np.ones((2, 1)), B2=np.array([[0.0], [1.0]]),
             C1=np.eye(2), C2=np.array([[1.0, 1.0]]), D11=np.zeros((2, 1)), D12=np.zeros((2, 1)),
             D21=np.zeros((1, 1)))
    assert main(["solve", str(f), "--restarts", "1", "--time-limit", "20", "--quiet"]) == 1
    cap = capsys.readouterr()
    last = cap.err.strip().splitlines()[-1]
    assert last.startswith("hifoojax: no controller can stabilize this plant: (A, B2) is not stabilizable")
    assert "--restarts" not in last  # (no advice that cannot help)
    assert "inf (no stabilizing controller found)" in cap.out and "verified" not in cap.out
    assert "controller reached (NOT stabilizing" in cap.out
    abscissa = float(cap.out.split("spectral abscissa:")[1].split()[0])
    assert abscissa >= 1.0 - 1e-9  # the uncontrollable pole at +1 stays


def test_not_stabilized_message_fits_the_cause():
    """Proven unstabilizable, stopped by the clock (with or without evaluated starts), or simply not found."""
    from hifoojax.cli import not_stabilized_message

    K = hj.Controller.static(np.zeros((1, 1)))

    def result(status, abscissas, reason=None):
        starts = [hj.StartRecord("randn", a, np.inf, 0, 0, "TIME_LIMIT") for a in abscissas]
        finite = [a for a in abscissas if np.isfinite(a)]
        return hj.HifooResult(K, np.inf, min(finite) if finite else np.nan, status, {}, starts, {}, 0, "P",
                              reason=reason)

    assert "no controller can stabilize this plant: X" in not_stabilized_message(
        result(hj.HifooStatus.NOT_STABILIZED, [1.0], reason="X"))
    msg = not_stabilized_message(result(hj.HifooStatus.TIME_LIMIT, [np.nan, np.nan]))
    assert "time limit" in msg and "no start was evaluated" in msg and "--time-limit" in msg and "--restarts" not in msg
    msg = not_stabilized_message(result(hj.HifooStatus.TIME_LIMIT, [4.5, np.nan]))
    assert "1 of 2 starts evaluated" in msg and "4.5" in msg and "--time-limit" in msg
    msg = not_stabilized_message(result(hj.HifooStatus.NOT_STABILIZED, [0.25]))
    assert "no start could be stabilized" in msg and "--restarts" in msg


def test_closed_pipe_ends_quietly():
    """`hifoojax list | head -1`: the reader closing the pipe is not an error."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # every write now fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "hifoojax.cli", "list"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, env=ENV, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 0 and proc.stderr == ""


def test_solve_ac8_json_plot_subprocess(tmp_path):
    """A real run as a user types it: progress on stderr, summary on stdout, JSON and two PNGs.

    AC8 with 10 starts is the quickstart's problem, so its compiled programs are shared.
    """
    js, png = tmp_path / "ac8.json", tmp_path / "ac8.png"
    rc, out, err = run_cli("solve", "AC8", "--restarts", "10", "--seed", "0", "--json", str(js), "--plot", str(png))
    assert rc == 0, err
    # progress: every stage seen, with starts done / total and the best value
    for stage in ("stage 1", "stage 2", "polish"):
        assert stage in err
    assert "10/10 starts" in err and "best" in err and "elapsed" in err
    # summary and JSON agree with an independent check of the controller
    d = json.loads(js.read_text())
    K = hj.HifooResult.from_dict(d).controller
    assert d["value"] <= 2.005 * (1 + 1e-3)  # HIFOO's published AC8 order-0 value (ACC 2008)
    P = hj.compleib("AC8")
    Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(P, K))
    assert np.max(np.linalg.eigvals(Acl).real) < 0
    peak = sweep_peak(Acl, Bcl, Ccl, Dcl)
    assert peak <= d["value"] * (1 + 1e-8) and d["value"] <= peak * (1 + 1e-3)
    assert d["full_order_bound"] <= d["value"]
    assert abs(d["full_order_bound"] - hj.full_order_hinf(P).gamma) <= 1e-6 * d["full_order_bound"]
    assert f"{d['value']:.8g}" in out and "full-order bound" in out and "Dk =" in out
    assert d["history"]["stage2"], "the JSON carries the optimization history"
    assert_png(png)
    assert_png(tmp_path / "ac8_history.png")


def test_orders_table_is_monotone_and_verified(capsys):
    """`hifoojax orders HE1 --orders 0-1`: one row per order, values independently checked, never increasing."""
    # (one worker thread here, the default below: the same value)
    assert main(["orders", "HE1", "--orders", "0-1", "--restarts", "3", "--seed", "0", "--quiet", "--workers", "1"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("plant HE1: nx=4") and out[1].split()[:3] == ["order", "H-infinity", "norm"]
    rows = [ln.split() for ln in out[2:]]
    assert [int(r[0]) for r in rows] == [0, 1]
    values = [float(r[1]) for r in rows]
    assert values[1] <= values[0] * (1 + 1e-9)  # order 1 is warm-started from order 0
    assert all(r[3] in ("success", "time_limit") for r in rows)
    # the printed order-0 value is what an independent hifoo run with the same seed verifies
    ref = hj.hifoo("HE1", 0, nrand=3, seed=0)
    assert values[0] == pytest.approx(ref.value, rel=1e-6)  # printed with 8 significant digits
    assert 0.0736 <= values[1] <= values[0]  # the full-order optimum (0.0736) bounds every order


def test_progress_bar_text():
    buf = io.StringIO()
    p = Progress(stream=buf, orders=[1, 2])
    for ev in ({"stage": "stage1", "done": 1, "total": 3, "best": -0.5, "elapsed": 1.0},
               {"stage": "stage2", "done": 2, "total": 3, "best": 1.5, "elapsed": 2.5},
               {"stage": "verify", "done": 0, "total": 1, "best": float("inf"), "elapsed": 3.0},
               {"stage": "stage1", "done": 0, "total": 3, "best": float("inf"), "elapsed": 0.1}):
        p(ev)
    p.close()
    text = buf.getvalue()
    assert "order 1: stage 1" in text and "order 1: stage 2" in text and "order 2: stage 1" in text
    # each polish round its own bar, labelled from the second on, in the same order
    buf = io.StringIO()
    p = Progress(stream=buf, orders=[0])
    for ev in ({"stage": "stage1", "done": 3, "total": 3, "best": -0.5, "elapsed": 1.0},
               {"stage": "polish", "round": 1, "done": 3, "total": 3, "best": 1.2, "elapsed": 2.0},
               {"stage": "polish", "round": 2, "done": 0, "total": 3, "best": 1.1, "elapsed": 3.0},
               {"stage": "polish", "round": 2, "done": 3, "total": 3, "best": 1.05, "elapsed": 4.0}):
        p(ev)
    p.close()
    rounds = buf.getvalue()
    assert "order 0: polish:" in rounds and "order 0: polish (round 2)" in rounds and "order 1" not in rounds
    assert "best 1.05" in rounds
    # gradient sampling (fewer starts) gets a bar of its own, in stage 2 and in each polish round; BFGS after
    # gradient sampling in stage 1 is the next order's stage 1
    buf = io.StringIO()
    p = Progress(stream=buf, orders=[0, 1])
    for ev in ({"stage": "stage1", "phase": "bfgs", "done": 3, "total": 3, "best": -0.5, "elapsed": 1.0},
               {"stage": "stage2", "phase": "bfgs", "done": 3, "total": 3, "best": 1.3, "elapsed": 2.0},
               {"stage": "stage2", "phase": "gs", "done": 0, "total": 1, "best": 1.25, "elapsed": 2.5},
               {"stage": "polish", "round": 1, "phase": "bfgs", "done": 2, "total": 2, "best": 1.2, "elapsed": 3.0},
               {"stage": "polish", "round": 1, "phase": "gs", "done": 1, "total": 1, "best": 1.15, "elapsed": 3.5},
               {"stage": "polish", "round": 2, "phase": "bfgs", "done": 0, "total": 2, "best": 1.15, "elapsed": 4.0},
               {"stage": "stage1", "phase": "bfgs", "done": 0, "total": 3, "best": 0.5, "elapsed": 0.1},
               {"stage": "stage1", "phase": "gs", "done": 0, "total": 1, "best": 0.4, "elapsed": 0.2},
               {"stage": "stage1", "phase": "bfgs", "done": 0, "total": 3, "best": 0.3, "elapsed": 0.1}):
        p(ev)
    p.close()
    phases = buf.getvalue()
    for label in ("order 0: stage 2 (H-inf):", "order 0: stage 2 (H-inf), gradient sampling: ",
                  "order 0: polish: ", "order 0: polish, gradient sampling: ", "order 0: polish (round 2): ",
                  "order 1: stage 1 (abscissa), gradient sampling: "):
        assert label in phases, label
    assert "1/1 starts" in phases and "best 1.15" in phases
    assert "\rstage 1 (abscissa): " in phases  # (a third order: past the list given, so unlabelled)
    assert "2/3 starts" in text and "best 1.5" in text and "2.5 s elapsed" in text
    quiet = io.StringIO()
    Progress(stream=quiet, enabled=False)({"stage": "stage1", "done": 1, "total": 3, "best": 0.0, "elapsed": 0.0})
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------------------
# the plots behind `solve --plot` (hifoojax.plotting)
# ---------------------------------------------------------------------------


def test_plot_sigma_peak_matches_hinfnorm(tmp_path):
    """The drawn largest singular value peaks at the certified norm (NumPy SVDs vs the level-set value)."""
    from hifoojax.plotting import plot_sigma

    P = hj.compleib("HE1")
    full = hj.full_order_hinf(P)
    # (the full-order loop's two bases disagree by 1.8e-7: certified to 1e-6, not to the default 1e-10)
    gamma, _omega = hj.hinfnorm(*hj.closed_loop(P, full.controller), rtol=1e-6)
    ax = plot_sigma(P, full.controller, bound=full.gamma, open_loop=True)
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert "HE1" in ax.get_title() and f"{float(gamma):.6g}" in ax.get_title()
    assert "rad/s" in ax.get_xlabel()
    cl = next(ln for ln in ax.get_lines() if ln.get_label() == "closed loop w→z: largest")
    assert np.nanmax(cl.get_ydata()) == pytest.approx(float(gamma), rel=1e-6)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lb.startswith("full-order bound") for lb in labels) and any("H∞ peak" in lb for lb in labels)
    assert any(lb.startswith("open loop") for lb in labels)
    ax.figure.savefig(tmp_path / "sigma.png")
    assert_png(tmp_path / "sigma.png")
    # the plant given as hifoo takes it: a (StateSpace, nmeas, ncon) triple draws the same closed loop
    pytest.importorskip("control")
    ax2 = plot_sigma((P.to_statespace(), P.ny, P.nu), full.controller)
    cl2 = next(ln for ln in ax2.get_lines() if ln.get_label() == "closed loop w→z: largest")
    assert np.nanmax(cl2.get_ydata()) == pytest.approx(float(gamma), rel=1e-6)


def test_plot_history_hand_made(tmp_path):
    from hifoojax.plotting import plot_history

    h = {"stage1": [{"start": 0, "kind": "randn", "evaluations": [2, 5, 9], "f": [0.3, 0.1, -0.02]},
                    {"start": 1, "kind": "scaled", "evaluations": [1, 4], "f": [0.05, -0.01]}],
         "stage2": [{"start": 0, "kind": "randn", "evaluations": [3, 8, 20], "f": [40.0, 5.0, 2.5]},
                    {"start": 1, "kind": "scaled", "evaluations": [2, 6], "f": [9.0, 3.0]}]}
    a1, a2 = plot_history(h, title="hand-made")
    assert a2.get_yscale() == "log" and a1.get_yscale() == "linear"
    assert "evaluations" in a1.get_xlabel() and "abscissa" in a1.get_ylabel() and "H∞" in a2.get_ylabel()
    best = [t.get_text() for t in a2.get_legend().get_texts() if t.get_text().startswith("lowest norm")]
    assert best == ["lowest norm 2.5"]
    a1.figure.savefig(tmp_path / "history.png")
    assert_png(tmp_path / "history.png")


def test_without_matplotlib_clear_errors(tmp_path):
    """matplotlib absent: the plot functions say how to install it, and `solve --plot` exits 2 at once."""
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "import hifoojax as hj\n"
        "from hifoojax.plotting import plot_sigma\n"
        "try:\n"
        "    plot_sigma('HE1', hj.Controller.static([[0.0], [0.0]]))\n"
        "except ImportError as e:\n"
        "    print('IMPORTERROR', e)\n"
        "from hifoojax.cli import main\n"
        f"print('RC', main(['solve', 'HE1', '--plot', {str(tmp_path / 'x.png')!r}]))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert "IMPORTERROR" in p.stdout and 'pip install "hifoojax[plot]"' in p.stdout
    assert "RC 2" in p.stdout and "pip install 'hifoojax[plot]'" in p.stderr
    assert not (tmp_path / "x.png").exists()


def test_solve_without_time_for_the_norm_says_so(monkeypatch, capsys):
    """A limit too short for the verification (its sweep estimate patched to 700 s, limit 600 s): exit 0,
    the report says the norm was not computed and the controller is the verified-stable one."""
    import hifoojax.synthesis.hifoo as hifoo_module

    monkeypatch.setattr(hifoo_module, "_verify_sweep_seconds", lambda n, m, p: 700.0)
    with pytest.warns(hj.HifooWarning, match="value NaN"):
        rc = main(["solve", "HE1", "--restarts", "2", "--time-limit", "600", "--quiet"])
    out = capsys.readouterr()
    assert rc == 0
    assert "not computed" in out.out and "spectral abscissa" in out.out
    assert "stopped early (time_limit)" in out.err


def test_fullorder_says_when_the_optimum_is_a_singular_limit():
    """BDT2's full-order optimum is the exact singular limit 0.232957 (paper 0.234): the output says that
    it is an infimum, so a user does not mistake the gap to the formed controller for an error."""
    code, out, err = run_cli("fullorder", "BDT2")
    assert code == 0, err
    gamma = float(out.split("full-order optimum gamma:")[1].split()[0])
    assert gamma == pytest.approx(0.234, rel=1e-2)
    assert "exact singular limit" in out and "infimum" in out
