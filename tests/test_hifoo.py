"""hj.hifoo against published HIFOO values (Gumussoy & Overton, ACC 2008), verified independently."""

import json
import math
import time

import numpy as np
import pytest

import hifoojax as hj
from reference import reference_hinf

pytest.importorskip("slycot")

SLACK = 1e-3  # relative slack allowed over the published value (the acceptance rule)


def _independent_value(plant, K):
    Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(plant, K))
    assert np.linalg.eigvals(Acl).real.max() < 0
    return reference_hinf(Acl, Bcl, Ccl, Dcl)


@pytest.mark.parametrize("seed", [0, 1])  # (the issue: seed 0, and check a second seed too)
@pytest.mark.parametrize("name, published", [("AC8", 2.005), ("HE1", 0.154), ("REA2", 1.149)])
def test_order0_reaches_published_value(name, published, seed):
    res = hj.hifoo(name, 0, nrand=10, seed=seed)
    assert res.status is hj.HifooStatus.SUCCESS
    ref = _independent_value(hj.compleib(name), res.controller)
    # the verified value is never below the independent reference (no exploited underestimate)
    assert res.value >= ref * (1 - 1e-9)
    assert ref <= published * (1 + SLACK), (name, ref, published)
    assert res.spectral_abscissa < 0 and res.value_certified is True
    assert len(res.starts) == 10 and all(s.kind in ("randn", "scaled", "norm-scaled") for s in res.starts)


def test_same_seed_same_controller_and_json_round_trip():
    r1 = hj.hifoo("HE1", 0, nrand=3, seed=1)
    r2 = hj.hifoo("HE1", 0, nrand=3, seed=1)
    np.testing.assert_array_equal(r1.controller.Dk, r2.controller.Dk)
    assert r1.value == r2.value
    back = hj.HifooResult.from_json(r1.to_json())
    np.testing.assert_array_equal(back.controller.Dk, r1.controller.Dk)
    assert back.controller == r1.controller == r2.controller  # (entry by entry; they compared by identity)
    assert back.value == r1.value and back.status is r1.status and back.value_certified is r1.value_certified is True
    json.loads(r1.to_json(), parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert "HE1" in repr(r1)
    assert back.history == r1.history


def test_json_is_strict_and_restores_non_finite_numbers():
    """NaN and inf (unevaluated starts, unstable ones, skipped stages) are written as strings, never as the
    NaN / Infinity literals strict parsers reject, and come back as floats in every field."""
    nan, inf = float("nan"), float("inf")
    res = hj.HifooResult(hj.Controller.static(np.array([[0.5, -2.0]])), nan, -1.0, hj.HifooStatus.TIME_LIMIT,
                         {"dnorm": nan, "evaldist": nan}, [hj.StartRecord("randn", nan, inf, 0, 0, "TIME_LIMIT"),
                                                           hj.StartRecord("scaled", 2.5, inf, 7, 9, "NOT_STABILIZED")],
                         {"stage1": 0.25, "stage2": nan, "total": 1.0}, 0, "X",
                         history={"stage1": [{"start": 0, "kind": "randn", "evaluations": [0], "f": [nan]},
                                             {"start": 1, "kind": "scaled", "evaluations": [1, 9], "f": [3.0, inf]}],
                                  "stage2": []})
    text = res.to_json()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    back = hj.HifooResult.from_json(text)
    for a, b in zip(back.starts, res.starts):
        assert (a.kind, a.iterations, a.evaluations, a.status) == (b.kind, b.iterations, b.evaluations, b.status)
        assert isinstance(a.abscissa, float) and isinstance(a.value, float)
        np.testing.assert_array_equal([a.abscissa, a.value], [b.abscissa, b.value])  # (NaN equals NaN here)
    assert np.isnan(back.value) and np.isnan(back.timings["stage2"]) and back.timings["stage1"] == 0.25
    assert np.isnan(back.history["stage1"][0]["f"][0]) and back.history["stage1"][1]["f"] == [3.0, inf]
    np.testing.assert_array_equal(back.controller.Dk, res.controller.Dk)


def test_boolean_options_refuse_non_booleans_and_verify_checks_its_inputs():
    for name in ("polish", "gradient_sampling"):
        for bad in ("no", None, 1, [True]):
            with pytest.raises(ValueError, match=f"option {name} must be True or False"):
                hj.hifoo("HE1", 0, nrand=1, options={name: bad})
    K = hj.Controller.static(np.array([[-0.3], [0.4]]))
    assert hj.verify("HE1", K)[0] == hj.verify(hj.compleib("HE1"), K)[0]  # (a name, as hifoo takes)
    with pytest.raises(hj.InvalidControllerError, match=r"Dk: has shape \(1, 1\), expected \(2, 1\)"):
        hj.verify("HE1", hj.Controller.static(np.zeros((1, 1))))
    with pytest.raises(hj.InvalidControllerError, match="expected an hj.Controller"):
        hj.verify("HE1", np.zeros((2, 1)))


def test_the_verifications_compilation_counts_as_compile_time(monkeypatch):
    """timings: compile + run = total, and the final verification's compilation (a first call's level-set
    program; here 5 s of blocking simulated) is compile time, not run time."""
    import hifoojax._compiled as compiled
    import hifoojax.synthesis.hifoo as hifoo_module

    real = hifoo_module.verify

    def compiling_verify(*args, **kwargs):
        compiled._add_blocked(5.0)
        return real(*args, **kwargs)

    monkeypatch.setattr(hifoo_module, "verify", compiling_verify)
    res = hj.hifoo("HE1", 0, nrand=2, seed=0, options={"maxit": 20})
    t = res.timings
    assert t["compile"] >= 5.0 and t["compile"] + t["run"] == pytest.approx(t["total"], abs=1e-9)


def test_worker_threads_do_not_change_the_result():
    """The starts run in groups on threads (option workers, default the usable cores); one thread or
    three give the same controller to the last bit (REA2: an odd group of its 5 starts is padded)."""
    runs = [hj.hifoo("REA2", 0, nrand=5, seed=2, options={"workers": w}) for w in (1, 3)]
    np.testing.assert_array_equal(runs[0].controller.Dk, runs[1].controller.Dk)
    assert runs[0].value == runs[1].value
    assert [s.evaluations for s in runs[0].starts] == [s.evaluations for s in runs[1].starts]
    with pytest.raises(ValueError, match="workers"):
        hj.hifoo("HE1", 0, nrand=2, options={"workers": 0})


def test_history_timings_and_progress():
    events = []
    r = hj.hifoo("HE1", 0, nrand=3, seed=1, progress=events.append)
    assert r.timings["compile"] + r.timings["run"] == pytest.approx(r.timings["total"])
    assert r.timings["compile"] >= 0 and r.timings["run"] > 0
    stages = [e["stage"] for e in events]
    assert stages[0] == "stage1" and stages[-1] == "verify" and "stage2" in stages
    assert all(0 <= e["done"] <= e["total"] for e in events)
    assert events[-1]["done"] == events[-1]["total"] == 1 and events[-1]["best"] == r.value  # (the end of it)
    # the polish's events say their round (from 1, in order); no other stage's do
    rounds = [e["round"] for e in events if e["stage"] == "polish"]
    assert rounds and rounds[0] == 1 and rounds == sorted(rounds)
    assert all("round" not in e for e in events if e["stage"] != "polish")
    # one history entry per start in stage 1 and per stabilized start in stage 2, evaluations increasing
    assert [e["start"] for e in r.history["stage1"]] == [0, 1, 2]
    assert {e["start"] for e in r.history["stage2"]} == {i for i, s in enumerate(r.starts) if np.isfinite(s.value)}
    for e in r.history["stage2"]:
        assert np.all(np.diff(e["evaluations"]) > 0) and np.all(np.diff(e["f"]) <= 0)
    best = min(e["f"][-1] for e in r.history["stage2"])
    assert best >= r.value * (1 - 1e-8)  # the verified value is not above what the optimizer saw (no exploited underestimate)


def test_plot_methods_need_a_known_plant():
    pytest.importorskip("matplotlib")
    r = hj.hifoo("HE1", 0, nrand=2, seed=0)
    assert r.plot_sigma() is not None and r.plot_history() is not None
    r.plant_name, r.plant = "my-plant", None
    with pytest.raises(ValueError, match="pass plant="):
        r.plot_sigma()
    assert r.plot_sigma(plant=hj.compleib("HE1")) is not None


def test_plot_sigma_draws_the_plant_the_result_was_designed_for(tmp_path):
    """A user's plant named like a bundled one (HE1 with C1 and D12 scaled by 3): plot_sigma drew COMPleib's
    HE1 (title 0.153865 against the result's 0.4616).  It now draws the result's own plant; read back from
    JSON, where only the name is known, the bundled plant is used only if its loop has the result's value."""
    pytest.importorskip("matplotlib")
    he1 = hj.compleib("HE1")
    mine = hj.Plant(he1.A, he1.B1, he1.B2, 3 * np.asarray(he1.C1), he1.C2, he1.D11, 3 * np.asarray(he1.D12), he1.D21,
                    he1.D22, name="HE1")
    r = hj.hifoo(mine, 0, nrand=2, seed=0)
    assert r.plant is mine
    truth = reference_hinf(*(np.asarray(M) for M in hj.closed_loop(mine, r.controller)))  # AB13DD / refined sweep
    drawn = float(r.plot_sigma().get_title().split("= ")[-1])
    assert drawn == pytest.approx(truth, rel=1e-5)
    path = tmp_path / "mine.json"
    r.to_json(path)
    back = hj.HifooResult.from_json(path)  # a path works as well as the text
    assert back.plant is None and back.value == r.value
    with pytest.raises(ValueError, match="is not the bundled HE1"):
        back.plot_sigma()
    assert float(back.plot_sigma(plant=mine).get_title().split("= ")[-1]) == pytest.approx(truth, rel=1e-5)
    genuine = hj.HifooResult.from_json(hj.hifoo("HE1", 0, nrand=2, seed=0).to_json())
    assert genuine.plot_sigma() is not None  # the bundled HE1 has that value
    assert r.time == r.timings["total"]


def test_hifoo_orders_needs_increasing_orders():
    for orders in ([1, 0], [], [0, 0], [-1, 0], [0.5]):
        with pytest.raises(ValueError, match="increasing sequence"):
            hj.hifoo_orders("HE1", orders)


def test_enns_low_orders_beat_published():
    """HIFOO's ENNS values: order 1 1.4256, order 2 1.2438; the sweep must be monotone."""
    r1, r2 = hj.hifoo_orders("ENNS", [1, 2], nrand=6, seed=0)
    P = hj.enns()
    v1, v2 = _independent_value(P, r1.controller), _independent_value(P, r2.controller)
    assert v1 <= 1.4256 * (1 + SLACK)
    assert v2 <= 1.2438 * (1 + SLACK)
    assert r2.value <= r1.value * (1 + 1e-9)


def test_not_stabilizable_is_a_status_not_an_exception():
    # the mode at +1 is uncontrollable: no controller can stabilize it
    P = hj.Plant(A=np.diag([1.0, -1.0]), B1=np.ones((2, 1)), B2=np.array([[0.0], [1.0]]),
                 C1=np.ones((1, 2)), C2=np.ones((1, 2)), D12=np.ones((1, 1)))
    res = hj.hifoo(P, 0, nrand=3)
    assert res.status is hj.HifooStatus.NOT_STABILIZED
    assert np.isinf(res.value) and res.value_certified is None
    assert res.spectral_abscissa == pytest.approx(1.0, abs=1e-6)
    # every start ends unstable (its optimizer converged: the mode does not depend on K), and the result says why
    assert [s.status for s in res.starts] == ["NOT_STABILIZED"] * 3
    assert "not stabilizable" in res.reason and "uncontrollable from u" in res.reason and "reason=" in repr(res)
    # strict JSON (no NaN or Infinity literals), and the per-start table comes back with its numbers
    text = res.to_json()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    back = hj.HifooResult.from_json(text)
    assert back.starts == res.starts and back.reason == res.reason and np.isinf(back.starts[0].value)


def test_an_uncertified_final_value_is_flagged_and_warned(monkeypatch):
    """When the final verification cannot certify the norm, the result says so (flag, repr, JSON) and hifoo warns."""
    import hifoojax.synthesis.hifoo as hifoo_module

    real_verify = hifoo_module.verify

    def uncertified(plant, controller, rtol=hifoo_module.VERIFY_RTOL, **kwargs):
        value, abscissa, omega, _ = real_verify(plant, controller, rtol, **kwargs)
        return value, abscissa, omega, False

    monkeypatch.setattr(hifoo_module, "verify", uncertified)
    with pytest.warns(hj.HifooWarning, match="could not certify"):
        res = hj.hifoo("HE1", 0, nrand=3, seed=1)
    assert res.value_certified is False and "not certified" in repr(res)
    assert hj.HifooResult.from_json(res.to_json()).value_certified is False


def test_structure_and_d22_end_to_end():
    """Decentralized (diagonal) static gain on a plant with D22 != 0; value checked independently."""
    P0 = hj.compleib("REA2")
    a = P0.arrays()
    P = hj.Plant(a["A"], a["B1"], a["B2"], a["C1"], a["C2"], a["D11"], a["D12"], a["D21"],
                 D22=0.05 * np.array([[1.0, -0.5], [0.3, 1.0]]))
    S = hj.Structure(Dk=[[np.nan, 0.0], [0.0, np.nan]])
    res = hj.hifoo(P, 0, nrand=4, seed=0, structure=S)
    assert res.status is hj.HifooStatus.SUCCESS
    assert res.controller.Dk[0, 1] == 0.0 and res.controller.Dk[1, 0] == 0.0
    ref = _independent_value(P, res.controller)
    assert res.value == pytest.approx(ref, rel=1e-7)


def test_structured_order_continuation(monkeypatch):
    """A structure that fixes entries of Dk only fits every order: hifoo_orders warm-starts the next order
    from the padded controller (monotone values).  A per-order dict whose order-1 structure the padded
    controller violates starts that order afresh; hifoo itself names the violation."""
    S = hj.Structure(Dk=[[np.nan], [0.0]])  # (HE1: 2 controls, 1 measurement; the second control unused)
    opts = {"maxit": 40, "gradient_sampling": False, "polish": False}  # (BFGS only: fewer programs to compile)
    r0, r1 = hj.hifoo_orders("HE1", [0, 1], nrand=2, seed=0, structure=S, options=opts)
    assert r1.starts[0].kind == "init" and r1.value <= r0.value * (1 + 1e-9)
    assert r0.controller.Dk[1, 0] == 0.0 and r1.controller.Dk[1, 0] == 0.0
    S1 = hj.Structure(Ak=[[-5.0]], Dk=[[np.nan], [0.0]])
    with pytest.raises(hj.InvalidControllerError, match="padded to order 1 as HIFOO pads.*does not respect"):
        hj.hifoo("HE1", 1, nrand=2, structure=S1, init=r0.controller)
    with pytest.raises(hj.InvalidControllerError, match=r"no entry for order\(s\) \[1\]"):
        hj.hifoo_orders("HE1", [0, 1], structure={0: S})
    # (the dict's routing, without optimizing again: each order gets its structure, and an init only if it fits)
    from hifoojax.synthesis import hifoo as driver

    calls = []

    def fake(plant, order, *, init=None, structure=None, **kwargs):
        calls.append((order, init, structure))
        return r0 if order == 0 else r1

    monkeypatch.setattr(driver, "hifoo", fake)
    driver.hifoo_orders("HE1", [0, 1], structure={0: S, 1: S1})
    assert calls == [(0, None, S), (1, None, S1)]
    calls.clear()
    driver.hifoo_orders("HE1", [0, 1], structure={0: S, 1: S})
    assert calls[1][0] == 1 and calls[1][1] is r0.controller and calls[1][2] is S


def test_init_controller_is_padded_and_never_worsened():
    base = hj.hifoo("HE1", 0, nrand=3, seed=0)
    res = hj.hifoo("HE1", 1, nrand=3, seed=0, init=base.controller)
    assert res.controller.order == 1
    assert res.starts[0].kind == "init"
    assert res.value <= base.value * (1 + 1e-9)


def test_init_controller_is_returned_when_the_verification_finds_the_winner_worse(monkeypatch):
    """When the final verification finds the optimizer's winner worse than the optimizer saw it (an
    evaluation it exploited was low; ENNS order 6 before a94ec8e: 1.131010 against 1.130327 for the order-5
    controller it started from), hifoo returns the supplied controller if that verifies better.  Here
    every controller but the supplied one verifies 1 higher than it is."""
    from hifoojax.synthesis import hifoo as driver

    base = hj.hifoo("HE1", 0, nrand=2, seed=0, options={"maxit": 20})
    K0 = np.asarray(base.controller.Dk)
    real_verify = driver.verify

    def pessimistic_verify(plant, K, **kw):
        value, abscissa, omega, certified = real_verify(plant, K, **kw)
        same = np.array_equal(np.asarray(K.Dk), K0)
        return (value if same else value + 1.0), abscissa, omega, certified

    monkeypatch.setattr(driver, "verify", pessimistic_verify)
    res = hj.hifoo("HE1", 0, nrand=2, seed=1, init=base.controller, options={"maxit": 20})
    np.testing.assert_array_equal(np.asarray(res.controller.Dk), K0)
    assert res.value == pytest.approx(base.value, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(order=-1), "order"), (dict(order=1.5), "order"), (dict(nrand=0), "nrand"),
     (dict(init=hj.Controller.static(np.ones((3, 3)))), "init"),
     (dict(structure=hj.Structure(Dk=np.full((1, 1), np.nan))), "Structure.Dk"),
     (dict(options={"bogus": 1}), "unknown hifoo option")],
)
def test_bad_inputs_raise_clear_errors(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        hj.hifoo("HE1", **{"order": 0, **kwargs})


def test_unknown_plant_name():
    with pytest.raises(KeyError, match="unknown COMPleib plant"):
        hj.hifoo("NOPE", 0)


def test_ctrl_c_in_stage_2_returns_the_best_verified_controller():
    """A KeyboardInterrupt between optimizer chunks (as Ctrl-C arrives there) ends the run promptly, with
    the best point stage 2 had reached (at least as good as its report saw), not a stage-1 point."""
    seen, best = [], []

    def interrupt_in_stage_2(event):
        seen.append(event["stage"])
        if event["stage"] == "stage2":
            best.append(event["best"])
            raise KeyboardInterrupt

    res = hj.hifoo("HE1", 0, nrand=3, seed=0, progress=interrupt_in_stage_2)
    assert res.status is hj.HifooStatus.INTERRUPTED
    assert seen.count("stage2") == 1 and "polish" not in seen
    assert np.isfinite(res.value) and res.spectral_abscissa < 0
    assert res.value == pytest.approx(_independent_value(hj.compleib("HE1"), res.controller), rel=1e-7)
    # at least as good as what the report saw (the other worker's group may have gone on until its chunk ended)
    assert res.value <= best[0] * (1 + 1e-7)
    assert len(res.starts) == 3 and "INTERRUPTED" in {s.status for s in res.starts}
    back = hj.HifooResult.from_dict(json.loads(json.dumps(res.to_dict())))
    assert back.status is hj.HifooStatus.INTERRUPTED and back.value == res.value


def test_a_real_ctrl_c_in_stage_2_returns_its_best_point(tmp_path):
    """SIGINT to a process running hifoo (both worker threads busy in stage 2): it returns with status
    INTERRUPTED and the best point stage 2 had reached, verified.  Before, the
    partial stage-2 states were dropped and a stage-1 point came back."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "child.py"
    # The child installs Python's SIGINT handler itself: a process started from a background job of a
    # non-interactive shell inherits SIGINT ignored, and Python then installs none (the child ran to
    # SUCCESS when the suite ran under nohup ... &).  From its third stage-2 report on it waits 2 s in
    # each report (on a worker thread; the main thread takes the signal meanwhile), so the signal lands in
    # stage 2 however short stage 2 is.
    script.write_text(
        "import json, signal, sys, time\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "import hifoojax as hj\n"
        "seen = []\n"
        "def progress(ev):\n"
        "    print('EV', ev['stage'], ev['best'], flush=True)\n"
        "    if ev['stage'] == 'stage2':\n"
        "        seen.append(1)\n"
        "        if len(seen) >= 3:\n"
        "            time.sleep(2.0)\n"
        "r = hj.hifoo('AC8', 0, nrand=4, seed=0, options={'workers': 2}, progress=progress)\n"
        "print('RESULT', json.dumps(r.to_dict()), flush=True)\n")
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    reported, sent, result = [], None, None
    try:
        for line in child.stdout:
            if line.startswith("EV stage2"):
                reported.append(float(line.split()[2]))
                if len(reported) == 3:
                    child.send_signal(signal.SIGINT)
                    sent = time.perf_counter()
            elif line.startswith("RESULT"):
                result = json.loads(line.split(" ", 1)[1])
        assert child.wait(timeout=120) == 0
    finally:
        child.kill()
    # (no wall-clock bound: with four jobs on the two cores the child took 52 s after the signal, mostly
    # its verification; the INTERRUPTED statuses below show that the signal stopped the optimizer)
    assert sent is not None and result is not None
    res = hj.HifooResult.from_dict(result)
    assert res.status is hj.HifooStatus.INTERRUPTED
    assert res.value == pytest.approx(_independent_value(hj.compleib("AC8"), res.controller), rel=1e-7)
    # at least as good as the best point the last report before the signal saw (f never increases)
    assert res.value <= reported[2] * (1 + 1e-7)
    assert any(s.status == "INTERRUPTED" for s in res.starts)


def test_ctrl_c_before_any_stable_point_propagates():
    def interrupt_at_once(event):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        hj.hifoo("HE1", 0, nrand=3, seed=0, progress=interrupt_at_once)


def test_verify_survives_a_huge_dynamic_range():
    """COMPleib FS with the time-limited controller of a library sweep (gains ~1e15): closed-loop poles from
    -4.2e-5 to -9.6e10.  The Schur-basis frequency sweep alone put the norm 2.5 % too high (9083863); the
    reference is the 40-digit (mpmath) level-set value of ``bench/compleib_sweep.py``, 8863499.485732159,
    with the peak at 0.3141532 rad/s and the abscissa -4.2071644e-5.  The level test's own (Hessenberg)
    gain at the peak is 0.4 % above that (8898663): its proof only brackets the norm in
    [8863499, 8898663], so the value, although accurate, is not reported as certified."""
    from hifoojax.synthesis.verification import verify

    P = hj.compleib("FS")
    Dk = np.array([[-4674377347027947.0, -1538863140881864.2, -196656014912.65308]])
    K = hj.Controller(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)), Dk)
    value, abscissa, omega, certified = verify(P, K)
    assert abs(value - 8863499.485732159) <= 1e-6 * 8863499.485732159
    assert abs(omega - 0.31415324138673195) <= 1e-5 * 0.31415324138673195
    assert abs(abscissa - -4.207164380110901e-05) <= 1e-4 * 4.207164380110901e-05
    assert certified is False


def test_verify_reports_the_frequency_of_the_value_it_returns(monkeypatch):
    """When the sweep raises the value above the level set's, the peak frequency is the sweep's too (and
    infinity when sigma_max(D) wins).  The level set is replaced by one that returns a low gain at a wrong
    frequency; the returned frequency must carry the returned gain (a direct LU evaluation)."""
    from hifoojax.synthesis import verification
    from hifoojax.synthesis.verification import closed_loop_numpy, verify

    rng = np.random.default_rng(7)
    A0 = rng.standard_normal((6, 6))
    A0 -= (np.linalg.eigvals(A0).real.max() + 0.3) * np.eye(6)
    P = hj.Plant(A0, rng.standard_normal((6, 2)), rng.standard_normal((6, 1)), rng.standard_normal((2, 6)),
                 rng.standard_normal((1, 6)))
    K = hj.Controller.static(np.zeros((1, 1)))  # (the closed loop is the stable open loop)
    A, B, C, D = closed_loop_numpy(P, K)
    true_value, true_omega, true_certified = verify(P, K)[0], verify(P, K)[2], verify(P, K)[3]
    low = hj.HinfInfo(*[np.asarray(v) for v in hj.hinf_info(A, B, C, D)])._replace(
        gamma=np.asarray(0.5 * true_value), omega=np.asarray(1e4), certified=np.asarray(True))
    monkeypatch.setattr(verification, "hinf_info", lambda *a, **k: low)
    value, _, omega, certified = verify(P, K)
    assert certified is False and value >= true_value * (1 - 1e-6) and np.isfinite(omega)
    gain = np.linalg.norm(C @ np.linalg.solve(1j * omega * np.eye(A.shape[0]) - A, B) + D, 2)
    assert gain == pytest.approx(value, rel=1e-12)
    assert true_certified is True and abs(omega - true_omega) <= 1e-2 * true_omega
    # a system whose largest gain is at infinity: D dominates every finite frequency
    P2 = hj.Plant(-np.eye(1), np.ones((1, 1)), np.ones((1, 1)), -np.ones((1, 1)), np.ones((1, 1)),
                  D11=3 * np.ones((1, 1)), D12=np.zeros((1, 1)), D21=np.zeros((1, 1)))
    monkeypatch.setattr(verification, "hinf_info", lambda *a, **k: low._replace(gamma=np.asarray(1.0)))
    value, _, omega, _ = verify(P2, hj.Controller.static(np.zeros((1, 1))))
    assert value == pytest.approx(3.0, rel=1e-12) and np.isinf(omega)


def test_verify_certifies_on_the_host_when_the_compiled_level_set_is_late(monkeypatch):
    """Under a time limit the compiled level set is not awaited past the deadline (a first call for a new
    size: its compilation alone took 9 s of a 5 s limit); verify then certifies on the host (SciPy) and
    gives the compiled path's value.  hifoo passes its deadline; without a limit it waits as before."""
    from hifoojax._compiled import CompileTimeout, _deadline
    from hifoojax.synthesis import verification
    from hifoojax.synthesis.verification import verify

    real = verification.hinf_info
    calls = []

    def late_under_a_deadline(*args, **kwargs):
        calls.append(_deadline())
        if _deadline() is not None:
            raise CompileTimeout("not compiled yet")
        return real(*args, **kwargs)

    res = hj.hifoo("HE1", 0, nrand=2, seed=0, options={"maxit": 30})
    P = hj.compleib("HE1")
    monkeypatch.setattr(verification, "hinf_info", late_under_a_deadline)
    for K in (res.controller, res.controller.padded(2)):
        v0, a0, w0, c0 = verify(P, K)
        v1, a1, w1, c1 = verify(P, K, deadline=time.perf_counter())
        assert c0 is c1 is True and a1 == a0 and v1 == pytest.approx(v0, rel=1e-9)
    assert calls == [None, calls[1], None, calls[3]] and calls[1] is not None
    calls.clear()
    timed = hj.hifoo("HE1", 0, nrand=2, seed=0, time_limit=120, options={"maxit": 30})
    assert calls and all(d is not None for d in calls)  # (every verification of the call had the deadline)
    assert timed.value_certified is True and timed.value == pytest.approx(_independent_value(P, timed.controller), rel=1e-7)


def test_host_level_set_certifies_a_peak_at_infinity(monkeypatch):
    """The host fallback certifies a norm equal to sigma_max(D) (a structural limit, as HF1's and CM4's optima)
    by the inverted system T(alpha / s), as the compiled level set does; a response flat at both ends (an
    all-pass) is tested only at raised levels and comes back uncertified, with the right value."""
    from hifoojax._compiled import CompileTimeout
    from hifoojax.synthesis import verification
    from hifoojax.synthesis.verification import verify

    def late(*args, **kwargs):
        raise CompileTimeout("not compiled yet")

    monkeypatch.setattr(verification, "hinf_info", late)
    zero = np.zeros((1, 1))
    # T(s) = 3 - 1/(s + 1): |T| rises from 2 at DC to 3 at infinity
    P = hj.Plant(-np.eye(1), np.ones((1, 1)), np.ones((1, 1)), -np.ones((1, 1)), np.ones((1, 1)),
                 D11=3 * np.ones((1, 1)), D12=zero, D21=zero)
    value, _, omega, certified = verify(P, hj.Controller.static(zero), deadline=time.perf_counter())
    assert certified is True and value == pytest.approx(3.0, rel=1e-12) and np.isinf(omega)
    # T(s) = (s - 1)/(s + 1), |T(j w)| = 1 at every frequency
    P = hj.Plant(-np.eye(1), np.ones((1, 1)), np.ones((1, 1)), -2 * np.ones((1, 1)), np.ones((1, 1)),
                 D11=np.ones((1, 1)), D12=zero, D21=zero)
    value, _, _, certified = verify(P, hj.Controller.static(zero), deadline=time.perf_counter())
    assert certified is False and value == pytest.approx(1.0, rel=1e-12)


def test_verify_searches_harder_when_the_level_test_is_disproved():
    """COMPleib HF2D10 with the time-limited controller of a library sweep (gains ~3e6, a closed-loop pole at
    -5.2e6, a broad flat peak).  With the old imaginary-axis tolerance the level test certified 161757.57 at
    0.1635 rad/s, verify's sweep found 161783.53, and hifoo reported that (flagged uncertified) while the
    40-digit mpmath peak of ``bench/compleib_sweep.py`` is 161790.545768297 at 0.1889606 rad/s.  The level
    test now finds it; the refined sweep that verify falls back on (uncertified or disproved level tests)
    finds it on its own as well."""
    import scipy.linalg

    from hifoojax.synthesis.verification import _refined_sweep, closed_loop_numpy, verify

    P = hj.compleib("HF2D10")
    Dk = np.array([[-3036921.46388947, 1973309.530257634, -624702.0559190752], [-115685.63933757381, 75171.27804301273, -23796.24973753843]])
    K = hj.Controller(np.zeros((0, 0)), np.zeros((0, P.ny)), np.zeros((P.nu, 0)), Dk)
    truth, w_truth = 161790.545768297, 0.1889605740916205
    value, abscissa, omega, certified = verify(P, K)
    assert abs(value - truth) <= 1e-8 * truth
    assert abs(omega - w_truth) <= 1e-3 * w_truth
    assert abscissa < 0 and certified is True
    A, B, C, D = closed_loop_numpy(P, K)
    Abal, T = scipy.linalg.matrix_balance(A)
    Ts, Z = scipy.linalg.schur(Abal.astype(complex), output="complex")
    g, w = _refined_sweep(A, B, C, D, Ts, Z.conj().T @ np.linalg.solve(T, B), C @ T @ Z, np.diag(Ts))
    assert abs(g - truth) <= 1e-8 * truth and abs(w - w_truth) <= 1e-3 * w_truth


def test_no_time_for_stage_2_returns_the_verified_stage_1_point(monkeypatch):
    """When the verification alone would end past the limit, stage 2 is skipped: the most stable stage-1
    point comes back verified, with status TIME_LIMIT (on the 484-state HF2D9_M484 the polish used to run
    one 29 s evaluation after the time was up)."""
    import hifoojax.synthesis.hifoo as hifoo_module

    # the verification is "expected" to take 590 of the 600 s; stage 1 then spends the other 10 s
    monkeypatch.setattr(hifoo_module, "_verify_sweep_seconds", lambda n, m, p: 590.0)
    slept = []

    def slow_once_stable(ev):
        if ev["stage"] == "stage1" and ev["best"] < 0 and not slept:
            slept.append(True)
            time.sleep(10.5)

    res = hj.hifoo("HE1", 0, nrand=3, seed=0, time_limit=600, progress=slow_once_stable)
    assert slept
    assert res.status is hj.HifooStatus.TIME_LIMIT
    assert res.value == pytest.approx(_independent_value(hj.compleib("HE1"), res.controller), rel=1e-7)
    assert res.value_certified is True and res.spectral_abscissa < 0
    stable = [s for s in res.starts if s.abscissa < 0]
    assert stable and all(s.status == "TIME_LIMIT" and np.isnan(s.value) for s in stable)
    assert res.spectral_abscissa == pytest.approx(min(s.abscissa for s in stable), rel=1e-6)
    assert res.history["stage2"] == []


def test_a_verification_longer_than_the_limit_returns_a_stable_controller_without_a_norm(monkeypatch):
    """When not even the verification's sweep fits in the limit (estimated 700 s against a 600 s limit;
    the wide 484- to 576-state COMPleib plants with a 30 s limit), stage 1 gets all the time, stage 2 is
    skipped and the norm is not computed: value NaN, a HifooWarning, the closed-loop stability still
    verified.  With options={'verify_over_limit': True} the norm is verified past the limit."""
    import hifoojax.synthesis.hifoo as hifoo_module

    monkeypatch.setattr(hifoo_module, "_verify_sweep_seconds", lambda n, m, p: 700.0)
    P = hj.compleib("HE1")
    with pytest.warns(hj.HifooWarning, match="value NaN"):
        res = hj.hifoo(P, 0, nrand=3, seed=0, time_limit=600)
    assert res.status is hj.HifooStatus.TIME_LIMIT
    assert np.isnan(res.value) and res.value_certified is None
    Acl = np.asarray(hj.closed_loop(P, res.controller)[0])
    assert res.spectral_abscissa == pytest.approx(np.linalg.eigvals(Acl).real.max(), rel=1e-8)
    assert res.spectral_abscissa < 0 and res.history["stage2"] == []
    assert res.timings["total"] < 60  # nothing waited for the "590 s" estimate
    assert np.isnan(hj.HifooResult.from_json(res.to_json()).value)
    forced = hj.hifoo(P, 0, nrand=3, seed=0, time_limit=600, options={"verify_over_limit": True})
    assert forced.value == pytest.approx(_independent_value(P, forced.controller), rel=1e-7)
    assert forced.value_certified is True and forced.status is hj.HifooStatus.TIME_LIMIT


def test_stage_1_stopped_by_the_clock_is_time_limit_not_unstabilizable(monkeypatch):
    """Stage 1 can end before the deadline because it leaves the verification its time.  If the clock
    stopped it (its starts say TIME_LIMIT), hifoo must say TIME_LIMIT, not NOT_STABILIZED, even though the
    overall deadline has not passed (COMPleib HF2D_IS1_M361 with a 30 s limit said not_stabilized).
    Here stage 1 gets a 1 ms limit; AC10's N(0,1) starts are far from stable."""
    import hifoojax.synthesis.hifoo as hifoo_module

    real_minimize = hifoo_module.minimize

    def stage_1_out_of_time(fun, x0, **kwargs):
        if math.isfinite(kwargs.get("fvalquit", -math.inf)):  # stage 1 (it stops at a stable point)
            kwargs["time_limit"] = 1e-3
        return real_minimize(fun, x0, **kwargs)

    monkeypatch.setattr(hifoo_module, "minimize", stage_1_out_of_time)
    res = hj.hifoo("AC10", 0, nrand=2, seed=0, time_limit=600.0, options={"scaled_fraction": 0.0})
    assert {s.status for s in res.starts} == {"TIME_LIMIT"}
    assert res.status is hj.HifooStatus.TIME_LIMIT
    assert np.isinf(res.value) and res.spectral_abscissa > 0 and res.value_certified is None


def test_stage_1_may_use_the_verifications_reserve_while_nothing_is_stable(monkeypatch):
    """Stage 1 leaves the verification its time only once a start is stable: with nothing stable there
    is nothing to verify.  Here the verification is estimated at 590 of a 600 s limit and stage 1 begins
    1 s into that reserve (it is made to wait): it still stabilizes, ends at its first stable report, and the
    stable point comes back verified with status TIME_LIMIT (before, stage 1 got 1 ms and nothing came back)."""
    import hifoojax.synthesis.hifoo as hifoo_module

    monkeypatch.setattr(hifoo_module, "_verify_sweep_seconds", lambda n, m, p: 590.0)
    real_minimize = hifoo_module.minimize
    given = []

    def stage_1_begins_in_the_reserve(fun, x0, **kwargs):
        if math.isfinite(kwargs.get("fvalquit", -math.inf)):  # stage 1 (it stops at a stable point)
            t0 = time.perf_counter()
            wait = max(kwargs["time_limit"] - 589.0, 0.0)  # (the reserve begins 590 s before the deadline)
            time.sleep(wait)
            kwargs["time_limit"] = max(kwargs["time_limit"] - (time.perf_counter() - t0), 1e-3)
            given.append((wait, kwargs["time_limit"]))
        return real_minimize(fun, x0, **kwargs)

    monkeypatch.setattr(hifoo_module, "minimize", stage_1_begins_in_the_reserve)
    P = hj.compleib("HE1")
    res = hj.hifoo(P, 0, nrand=3, seed=0, time_limit=600.0, options={"verify_over_limit": True})
    assert given and given[0][0] > 0 and given[0][1] > 500  # stage 1 had the reserve's time
    assert res.status is hj.HifooStatus.TIME_LIMIT and res.history["stage2"] == []
    assert res.spectral_abscissa < 0 and res.value_certified is True
    assert res.value == pytest.approx(_independent_value(P, res.controller), rel=1e-7)
    assert res.timings["total"] < 120  # stage 1 ended at its first stable report, not at the deadline


def test_sweep_norm_bound_never_changes_the_comparison():
    """verify's sweep skips the SVD where ||G||_F or sqrt(||G||_1 ||G||_inf) is below the level: the
    answer must be exactly that of the SVD, for rank-one (bound = sigma_max) and generic matrices."""
    from hifoojax.synthesis.verification import _exceeds

    rng = np.random.default_rng(3)
    mats = [rng.standard_normal((40, 36)) + 1j * rng.standard_normal((40, 36)),
            np.outer(rng.standard_normal(50), rng.standard_normal(45)) * (1 + 2j),
            rng.standard_normal((3, 2)), np.zeros((4, 4))]
    for G in mats:
        s = np.linalg.norm(G, 2)
        for level in (0.0, s * 0.5, s * (1 - 1e-9), s, s * (1 + 1e-9), s * 2, 1e300):
            assert _exceeds(G, level) == (s > level), (G.shape, level / max(s, 1e-300))


def test_verify_of_a_wide_system_agrees_with_ab13dd():
    """A 60-state loop with 45 exogenous inputs and 48 performance outputs (the sweep's norm bounds and
    full SVDs both in use), with a lightly damped mode: verify against SLICOT and a dense sweep."""
    from hifoojax.synthesis.verification import verify
    from reference import random_stable_system

    rng = np.random.default_rng(11)
    A, B1, C1, D11 = random_stable_system(rng, 60, 45, 48, with_d=True, resonance=True)
    B2, C2 = rng.standard_normal((60, 1)), rng.standard_normal((1, 60))
    P = hj.Plant(A=A, B1=B1, B2=B2, C1=C1, C2=C2, D11=D11, D12=np.zeros((48, 1)), D21=np.zeros((1, 45)))
    K = hj.Controller.static(np.zeros((1, 1)))
    value, abscissa, omega, certified = verify(P, K)
    ref = reference_hinf(A, B1, C1, D11)
    assert certified
    assert abscissa == pytest.approx(np.linalg.eigvals(A).real.max(), rel=1e-9)
    assert abs(value - ref) <= 1e-9 * ref


def test_fresh_fraction_mixes_perturbations_of_init_with_fresh_starts():
    """With init, HIFOO's starts are init plus nrand perturbations (fresh_fraction 0, hifoo's default);
    hifoo_orders draws half of them fresh (ENNS order 5 from order 4: 1.1603 from perturbations alone,
    1.1421 from fresh starts)."""
    base = hj.hifoo("HE1", 0, nrand=2, seed=0)
    hifoo_like = hj.hifoo("HE1", 1, nrand=4, seed=0, init=base.controller, options={"maxit": 5, "gs_maxit": 2})
    assert [s.kind for s in hifoo_like.starts] == ["init"] + ["init+perturbation"] * 4
    mixed = hj.hifoo("HE1", 1, nrand=4, seed=0, init=base.controller,
                     options={"fresh_fraction": 0.5, "maxit": 5, "gs_maxit": 2})
    assert [s.kind for s in mixed.starts] == ["init", "init+perturbation", "init+perturbation", "randn", "norm-scaled"]
    r0, r1 = hj.hifoo_orders("HE1", [0, 1], nrand=4, seed=0, options={"maxit": 5, "gs_maxit": 2})
    assert [s.kind for s in r1.starts] == [s.kind for s in mixed.starts]
    assert r1.value <= r0.value * (1 + 1e-9)
    with pytest.raises(ValueError, match="fresh_fraction"):
        hj.hifoo("HE1", 0, nrand=2, options={"fresh_fraction": 2})


def test_randn_starts_run_in_the_controllers_own_entries_as_hifoo():
    """A randn start is optimized in the controller's own entries (HIFOO's BFGS, H0 = I there): its stage 1
    is minimize() of the abscissa with no scaling at all; with randn_in_plant_scale it is not."""
    import jax

    from hifoojax.nonsmooth import minimize
    from hifoojax.synthesis.objectives import make_abscissa_objective

    P = hj.compleib("AC8")
    opts = {"scaled_fraction": 0.0, "maxit": 30, "gs_maxit": 2, "polish": False}
    res = hj.hifoo(P, 0, nrand=1, seed=0, options=opts)
    assert [s.kind for s in res.starts] == ["randn"]
    # the start as hifoo draws it: key -> (starts, gs1, gs2, gs3); starts -> (perturbations, fresh)
    k_starts, k_gs1, _, _ = jax.random.split(jax.random.PRNGKey(0), 4)
    par = hj.Parameterization(0, P.nu, P.ny)
    x0 = np.asarray(jax.random.normal(jax.random.split(k_starts)[1], (1, par.nvar)))
    direct = minimize(make_abscissa_objective(P, par), x0, key=k_gs1, fvalquit=-1e-6,
                      normtol=1e-3, evaldist=1e-3, maxit=30, gs_maxit=2, lane_batch=1)
    assert res.starts[0].abscissa == pytest.approx(float(direct.f[0]), rel=1e-12)
    assert res.history["stage1"][0]["f"][-1] == pytest.approx(float(direct.f[0]), rel=1e-12)
    scaled = hj.hifoo(P, 0, nrand=1, seed=0, options={**opts, "randn_in_plant_scale": True})
    assert scaled.starts[0].abscissa != pytest.approx(res.starts[0].abscissa, rel=1e-6)
    with pytest.raises(ValueError, match="randn_in_plant_scale"):
        hj.hifoo("HE1", 0, nrand=1, options={"randn_in_plant_scale": "yes"})


def test_polish_in_point_relative_coordinates_is_never_worse():
    """The polish runs HIFOO's fresh BFGS + GS in the start's coordinates and, beside it, one in
    coordinates relative to the best point (``point_scale``); the better of the two is kept.  Without
    a time limit the result is therefore never worse than with the second run switched off, and the
    verified value is the independent reference's."""
    from hifoojax.synthesis.hifoo import point_scale
    from reference import reference_hinf

    x, s = np.array([2.0, -1e-9, 0.0]), np.array([1.0, 1.0, 10.0])
    assert np.array_equal(point_scale(x, s), [2.0, 1e-3, 1e-2])
    P = hj.compleib("REA2")
    opts = {"maxit": 200, "gs_maxit": 5}
    off = hj.hifoo(P, 0, nrand=2, seed=3, options={**opts, "polish_point_scale": False})
    on = hj.hifoo(P, 0, nrand=2, seed=3, options=opts)
    assert on.value <= off.value * (1 + 1e-12)
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, on.controller))
    assert on.value == pytest.approx(reference_hinf(A, B, C, D), rel=1e-6)
    with pytest.raises(ValueError, match="polish_point_scale"):
        hj.hifoo("HE1", 0, nrand=1, options={"polish_point_scale": 1})


def test_stage_2_keeps_the_stage2_margin():
    """``stage2_margin`` holds in stage 2 and the polish: with a margin that binds (HE1's order-0 optimum has
    abscissa -0.13), every start's stage-1 point, the stage-2 iterates and the winner keep
    ``max Re eig(Acl) < -margin``, and the verified value is the reference's."""
    from reference import reference_hinf

    P = hj.compleib("HE1")
    free = hj.hifoo(P, 0, nrand=3, seed=0)
    assert free.spectral_abscissa > -0.15  # the margin below binds
    loose = hj.hifoo(P, 0, nrand=3, seed=0, options={"stability_margin": 0.2})  # stage 1 only: drifts back
    assert loose.spectral_abscissa > -0.2
    res = hj.hifoo(P, 0, nrand=3, seed=0, options={"stage2_margin": 0.2})  # (stage 1 then stops below -0.2 too)
    assert res.status is hj.HifooStatus.SUCCESS
    # The optimizer presses the winner against the margin: the verification's own eigenvalues (SciPy's
    # Schur form) may put it a rounding error beyond (3748fc8's extra polish lanes: -0.19999999999999366)
    assert res.spectral_abscissa < -0.2 + 1e-12
    assert all(s.abscissa < -0.2 for s in res.starts if np.isfinite(s.value))
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, res.controller))
    assert res.value == pytest.approx(reference_hinf(A, B, C, D), rel=1e-6)


def test_scaled_start_sizes_can_be_log_spaced():
    """``scaled_start_size=(lo, hi)``: the scaled starts are N(0, s_k^2) in plant-scaled coordinates with
    s_k log-spaced from lo to hi; the same random draws as a single size, only rescaled.  They take the two
    coordinate systems in turn, and each start is optimized in the one it was drawn in."""
    import jax

    from hifoojax.synthesis.hifoo import DEFAULT_OPTIONS, _starting_points
    from hifoojax.synthesis.objectives import norm_scale, variable_scale

    P = hj.compleib("AC8")
    par = hj.Parameterization(1, P.nu, P.ny)
    scales = {"gains": variable_scale(P, par), "norms": norm_scale(P, par)}
    key = jax.random.PRNGKey(5)
    one, kinds, S = _starting_points(key, 6, par, scales, None, {**DEFAULT_OPTIONS, "scaled_start_size": 1.0})
    spread, _, _ = _starting_points(key, 6, par, scales, None, {**DEFAULT_OPTIONS, "scaled_start_size": (0.1, 1.0)})
    assert kinds == ["randn"] * 3 + ["norm-scaled", "scaled", "norm-scaled"]
    np.testing.assert_array_equal(S[:3], 1.0)  # HIFOO's N(0, 1) starts: the entries themselves
    for k, c in enumerate(["norms", "gains", "norms"]):
        np.testing.assert_array_equal(S[3 + k], scales[c])
    np.testing.assert_array_equal(spread[:3], one[:3])
    for k, s in enumerate([0.1, 10 ** -0.5, 1.0]):
        np.testing.assert_allclose(spread[3 + k], s * one[3 + k], rtol=1e-12)
    only, kinds_only, _ = _starting_points(key, 6, par, scales, None, {**DEFAULT_OPTIONS, "scaled_coordinates": ("gains",)})
    assert kinds_only == ["randn"] * 3 + ["scaled"] * 3
    np.testing.assert_allclose(only[3] / scales["gains"], one[3] / scales["norms"] / 10, rtol=1e-12)  # size 0.1
    for bad in [(1.0, 0.1), (0.1,), (0.1, 1.0, 2.0), -1.0, (0.0, 1.0)]:
        with pytest.raises(ValueError, match="scaled_start_size"):
            hj.hifoo("HE1", 0, nrand=2, options={"scaled_start_size": bad})
    for bad in [(), ("gain",), "gains", None]:
        with pytest.raises(ValueError, match="scaled_coordinates"):
            hj.hifoo("HE1", 0, nrand=2, options={"scaled_coordinates": bad})


def test_plants_of_equal_shapes_share_compiled_programs(monkeypatch):
    """The plant's matrices are arguments of the compiled programs, not constants: a second plant of the
    same shapes (a gain-scheduling point, say) compiles nothing new, and its result is its own."""
    from hifoojax import _compiled, _memory_maps

    # Start far below the memory-mapping limit: in the full suite the guard that drops every compiled
    # program near it (_memory_maps.relieve_pressure) once fired between the two calls (2 compilations).
    _memory_maps.clear_caches()
    P = hj.compleib("HE1")
    opts = {"maxit": 40, "gs_maxit": 2, "background_compile": False}
    first = hj.hifoo(P, 0, nrand=2, seed=0, options=opts)
    compiled = []
    original = _compiled.Program._compile
    monkeypatch.setattr(_compiled.Program, "_compile", lambda self, args: compiled.append(1) or original(self, args))
    rng = np.random.default_rng(0)
    Q = hj.Plant(P.A * (1 + 0.05 * rng.standard_normal(P.A.shape)), P.B1, P.B2, P.C1, P.C2,
                 P.D11, P.D12, P.D21, name="HE1-perturbed")
    second = hj.hifoo(Q, 0, nrand=2, seed=0, options=opts)
    assert compiled == []
    assert second.value != first.value
    Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(Q, second.controller))
    assert second.value == pytest.approx(reference_hinf(Acl, Bcl, Ccl, Dcl), rel=1e-6)


def _join_compile_threads():
    import threading

    for th in threading.enumerate():
        if th.name.startswith("hifoojax-compile"):
            th.join()


def test_compile_ahead_skips_steps_a_previous_call_ended_before(monkeypatch):
    """A warm call does not trace again, on its compile thread, the programs a previous call of the
    same problem ended without reaching (tracing holds the GIL the threads driving the starts need)."""
    from hifoojax.synthesis import hifoo as mod

    hj.hifoo("HE1", 0, nrand=2, seed=3)  # every program the run needs is compiled
    _join_compile_threads()
    mod._NOT_NEEDED_AHEAD.clear()
    steps = []

    def slow(*args, **kwargs):  # the first step outlasts the call: the later ones are not reached
        steps.append("bfgs" if kwargs.get("gradient_sampling_programs") is False else kwargs.get("gs_start"))
        time.sleep(1.5)

    monkeypatch.setattr(mod, "precompile", slow)
    monkeypatch.setattr(mod, "precompile_hinf_info", lambda *a, **k: steps.append("verify"))
    hj.hifoo("HE1", 0, nrand=2, seed=3)
    _join_compile_threads()
    assert steps == ["bfgs"]
    assert {k[0] for k in mod._NOT_NEEDED_AHEAD} == {"verify", "sampling", "polish"}
    steps.clear()
    monkeypatch.setattr(mod, "precompile", lambda *a, **k: steps.append("fast"))
    r = hj.hifoo("HE1", 0, nrand=2, seed=3)
    _join_compile_threads()
    assert steps == ["fast"] and r.status is hj.HifooStatus.SUCCESS  # only the step it reached before


def test_polish_restarts_from_the_best_point_in_gain_coordinates_and_perturbed():
    """``polish_restarts`` adds polishing lanes in the plant's gain coordinates: the best point itself
    (unless its start ran in those already), then copies moved by N(0, 1) directions of relative sizes
    ``size x 1, sqrt(10), 10, ...``; the best lane wins, the value is verified independently, and the
    same seed repeats it bit for bit."""
    import jax
    from hifoojax.synthesis.hifoo import _restart_points
    from reference import reference_hinf

    x, s = np.array([3.0, -4.0, 0.5]), np.array([1.0, 2.0, 0.1])
    key = jax.random.PRNGKey(5)
    z = x / s
    for same, count in ((True, 3), (False, 4)):
        X = _restart_points(key, x, s, count, 1e-3, same_coordinates=same)
        assert X.shape == (count, 3)
        if not same:
            assert np.array_equal(X[0], x)
            X = X[1:]
        xi = np.asarray(jax.random.normal(key, (3, 3)))
        for k in range(3):
            np.testing.assert_allclose((X[k] - x) / s, 1e-3 * 10 ** (k / 2) * np.linalg.norm(z) * xi[k], rtol=1e-12)
    P = hj.compleib("REA2")
    opts = {"maxit": 200, "gs_maxit": 5, "polish_restarts": 2}
    a = hj.hifoo(P, 0, nrand=2, seed=3, options=opts)
    b = hj.hifoo(P, 0, nrand=2, seed=3, options=opts)
    assert a.value == b.value and np.array_equal(np.asarray(a.controller.Dk), np.asarray(b.controller.Dk))
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, a.controller))
    assert a.value == pytest.approx(reference_hinf(A, B, C, D), rel=1e-6)
    for bad in ({"polish_restarts": -1}, {"polish_restarts": 1.5}, {"polish_restarts": True}):
        with pytest.raises(ValueError, match="polish_restarts"):
            hj.hifoo("HE1", 0, nrand=1, options=bad)
    with pytest.raises(ValueError, match="polish_perturbation_size"):
        hj.hifoo("HE1", 0, nrand=1, options={"polish_perturbation_size": 0.0})


def test_polish_rounds_repeat_while_the_value_still_falls(monkeypatch):
    """``polish_rounds``: the polish runs again from its own result while a round lowered the value by more
    than ``polish_round_rtol``, at most ``polish_rounds`` times; 1 is a single polish, and the returned
    value is the last round's best, verified independently."""
    import hifoojax.synthesis.hifoo as mod
    from reference import reference_hinf

    calls = []
    real = mod._minimize_objective

    def recording(objective, Z, S, **kw):
        r = real(objective, Z, S, **kw)
        calls.append((objective, np.array(Z), float(np.min(np.where(np.isfinite(r.f), r.f, np.inf)))))
        return r

    monkeypatch.setattr(mod, "_minimize_objective", recording)
    P = hj.compleib("HE1")
    # a short BFGS (maxit 4) leaves each round far from converged: the rounds go on
    opts = {"maxit": 4, "gs_maxit": 2, "polish_restarts": 0, "polish_rounds": 3, "polish_round_rtol": 1e-6}
    r = hj.hifoo(P, 0, nrand=1, seed=1, options=opts)
    hinf = [c for c in calls if c[0] is calls[-1][0]]  # stage 2, then the polish rounds
    rounds = hinf[1:]
    assert 2 <= len(rounds) <= 3  # (HE1 at maxit 4: the first round lowers the value by far more than 1e-6)
    f = [hinf[0][2]] + [c[2] for c in rounds]
    for k in range(1, len(rounds)):  # a round after another only when that one lowered the value enough
        assert f[k] < min(f[:k]) * (1 - 1e-6)
        np.testing.assert_array_equal(rounds[k][1][0], rounds[k][1][1])  # (both lanes from one point)
    assert len(rounds) == 3 or not f[-1] < min(f[:-1]) * (1 - 1e-6)
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, r.controller))
    assert r.value == pytest.approx(reference_hinf(A, B, C, D), rel=1e-6)
    assert r.value <= min(f) * (1 + 1e-6)
    calls.clear()
    hj.hifoo(P, 0, nrand=1, seed=1, options={**opts, "polish_rounds": 1})
    assert len([c for c in calls if c[0] is calls[-1][0]]) == 2
    for bad in ({"polish_rounds": -1}, {"polish_rounds": 2.0}, {"polish_round_rtol": 1.0}, {"polish_round_rtol": -1e-3}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            hj.hifoo("HE1", 0, nrand=1, options=bad)
