"""Known-answer tests of hifoojax.nonsmooth.minimize (references independent of the code)."""

import threading
import time

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from hifoojax.nonsmooth import Interrupted, Status, minimize
from hifoojax.nonsmooth.minimize import _programs, _resolve


def rosen(x):
    return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)


def cheb_rosen(x):
    """Nesterov's nonsmooth Chebyshev-Rosenbrock; minimum 0 at (1, ..., 1)."""
    return (x[0] - 1.0) ** 2 / 4.0 + jnp.sum(jnp.abs(x[1:] - 2.0 * x[:-1] ** 2 + 1.0))


def _clarabel_solve(P, q, A, b, cones):
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(sp.csc_matrix(P), q, sp.csc_matrix(A), b, cones, s).solve()
    assert sol.status == clarabel.SolverStatus.Solved
    return sol.obj_val


@pytest.mark.parametrize("n", [2, 10])
def test_rosenbrock(n):
    x0 = np.random.default_rng(n).uniform(-1.5, 1.5, (4, n))
    r = minimize(rosen, x0)
    assert np.all(r.f <= 1e-10)
    assert np.all(r.status == Status.CONVERGED)
    np.testing.assert_allclose(r.x, 1.0, atol=1e-4)


def test_cheb_rosenbrock_n2():
    x0 = np.random.default_rng(2).uniform(-1, 1, (8, 2))
    r = minimize(cheb_rosen, x0)
    assert np.mean(r.f <= 1e-7) >= 0.75
    ok = r.f <= 1e-7
    assert np.all(r.dnorm[ok] <= 1e-5)
    np.testing.assert_allclose(r.x[ok], 1.0, atol=1e-3)


def test_cheb_rosenbrock_n5():
    # Genuinely hard (Guerbuezbalaban & Overton 2012): 16 Clarke stationary points and a
    # narrow curved valley; BFGS + GS stalls at nonminimizing points from many starts.
    x0 = np.random.default_rng(5).uniform(-1, 1, (16, 5))
    f0 = np.array([float(cheb_rosen(jnp.asarray(x))) for x in x0])
    r = minimize(cheb_rosen, x0, maxit=3000)
    assert np.all(r.f <= f0)
    assert np.all(r.f >= 0)
    # What is achieved (reported, see the note): large decrease from every start,
    # a certificate of approximate stationarity for the certified ones.
    assert np.median(r.f / f0) < 0.05
    assert r.f[r.best] < 1e-2
    conv = r.status == Status.CONVERGED
    assert np.all(r.dnorm[conv] <= 1e-6)


def test_max_of_affine_vs_lp():
    rng = np.random.default_rng(11)
    m, n = 30, 6
    A = rng.standard_normal((m, n))
    b = rng.standard_normal(m)
    # LP: min t s.t. A x + b <= t 1 ;  variables (x, t); A_c z + s = b_c, s >= 0
    Ac = np.hstack([A, -np.ones((m, 1))])
    q = np.zeros(n + 1)
    q[-1] = 1.0
    fstar = _clarabel_solve(np.zeros((n + 1, n + 1)), q, Ac, -b, [clarabel.NonnegativeConeT(m)])
    Aj, bj = jnp.asarray(A), jnp.asarray(b)
    fun = lambda x: jnp.max(Aj @ x + bj)  # noqa: E731
    r = minimize(fun, rng.standard_normal((8, n)))
    assert abs(r.f[r.best] - fstar) <= 1e-6 * max(1.0, abs(fstar))
    assert np.all(r.f >= fstar - 1e-9)


def _svec(M):
    k = M.shape[0]
    return np.array([M[i, j] * (1.0 if i == j else np.sqrt(2.0)) for j in range(k) for i in range(j + 1)])


def test_max_eigenvalue_vs_sdp():
    rng = np.random.default_rng(3)
    k, n = 6, 4
    sym = lambda M: (M + M.T) / 2  # noqa: E731
    Ms = [sym(rng.standard_normal((k, k))) for _ in range(n + 1)]
    # SDP: min t s.t. t I - A0 - sum x_i A_i >= 0; s = b - A z with z = (x, t)
    Acol = [_svec(Mi) for Mi in Ms[1:]] + [-_svec(np.eye(k))]
    Ac = np.column_stack(Acol)
    q = np.zeros(n + 1)
    q[-1] = 1.0
    fstar = _clarabel_solve(np.zeros((n + 1, n + 1)), q, Ac, -_svec(Ms[0]), [clarabel.PSDTriangleConeT(k)])
    A0, Ai = jnp.asarray(Ms[0]), jnp.asarray(np.stack(Ms[1:]))
    fun = lambda x: jnp.linalg.eigvalsh(A0 + jnp.tensordot(x, Ai, axes=1))[-1]  # noqa: E731
    r = minimize(fun, rng.standard_normal((8, n)))
    assert abs(r.f[r.best] - fstar) <= 1e-6 * max(1.0, abs(fstar))
    assert np.all(r.f >= fstar - 1e-9)


def test_infinite_outside_region_never_entered():
    c = jnp.array([2.0, 1.0, 0.0])

    def fun(x):  # minimizer of the finite part is outside the unit ball
        inside = x @ x < 1.0
        val = jnp.sum(jnp.abs(x - c)) + (x - c) @ (x - c)
        return jnp.where(inside, val, jnp.inf)

    x0 = np.random.default_rng(0).uniform(-0.5, 0.5, (6, 3))
    r = minimize(fun, x0, history=True, maxit=200)
    h = r.history
    assert np.all(np.isfinite(h) | np.isnan(h))  # never +inf
    assert np.all(np.isfinite(r.f))
    assert np.all(np.sum(r.x**2, axis=1) < 1.0)
    # monotone decrease along every run
    for row, ev, n in zip(h, r.history_evaluations, r.evaluations):
        keep = ~np.isnan(row)
        assert np.all(np.diff(row[keep]) <= 0)
        # evaluation counts rise strictly along the run and end at or below the total
        assert np.all(np.diff(ev[keep]) >= 1) and ev[keep][-1] <= n
    # the optimum is on the boundary: we get close to it
    assert np.all(np.sum(r.x**2, axis=1) > 0.99)


def test_batch_equals_single_calls_and_deterministic():
    x0 = np.random.default_rng(9).uniform(-1, 1, (32, 3))
    key = jax.random.PRNGKey(42)
    opts = dict(maxit=60, gs_maxit=5)
    rb = minimize(cheb_rosen, x0, key=key, **opts)
    rb2 = minimize(cheb_rosen, x0, key=key, **opts)
    for field in ("x", "f", "status", "dnorm", "evaldist", "iterations", "evaluations", "best"):
        np.testing.assert_array_equal(getattr(rb, field), getattr(rb2, field))  # same seed, same output (bitwise)
    assert rb.history is None and rb2.history is None
    for i in range(32):
        ri = minimize(cheb_rosen, x0[i], key=key, **opts)
        np.testing.assert_allclose(ri.x[0], rb.x[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ri.f[0], rb.f[i], rtol=0, atol=1e-12)
        assert ri.status[0] == rb.status[i]
        assert ri.iterations[0] == rb.iterations[i]
        assert ri.evaluations[0] == rb.evaluations[i]


def test_status_codes():
    bad = lambda x: jnp.where(x[0] > 0, jnp.sum(x**2), jnp.inf)  # noqa: E731
    r = minimize(bad, np.array([[-1.0, 0.0], [1.0, 1.0]]))
    assert r.status[0] == Status.NONFINITE_START and r.status[1] == Status.CONVERGED
    assert r.evaluations[0] == 1 and r.best == 1
    np.testing.assert_array_equal(r.x[0], [-1.0, 0.0])
    r = minimize(rosen, np.array([-1.2, 1.0]), maxit=3, gradient_sampling=False)
    assert r.status[0] == Status.MAX_ITERATIONS and r.iterations[0] == 3
    r = minimize(rosen, np.array([-1.2, 1.0]), fvalquit=1.0)
    assert r.status[0] == Status.FVALQUIT and 0 <= r.f[0] < 1.0
    r = minimize(lambda x: x[0] + x[1] ** 2, np.array([0.0, 1.0]), gradient_sampling=False)
    assert r.status[0] == Status.UNBOUNDED


def test_time_limit_and_no_recompile():
    def slow(x):
        y = jax.lax.fori_loop(0, 20000, lambda i, y: jnp.sin(y) + 1e-3, x[0])
        return cheb_rosen(x) + 1e-12 * y

    x0 = np.random.default_rng(1).uniform(-1, 1, (2, 5))
    opts = dict(maxit=100000, normtol=0.0, time_limit=1.5)
    minimize(slow, x0, **opts)  # compile
    t = time.perf_counter()
    r = minimize(slow, x0, **opts)
    elapsed = time.perf_counter() - t
    assert np.all(r.status == Status.TIME_LIMIT)
    assert elapsed < 1.5 + 5.0  # honoured up to one chunk and the final certificate (generous: shared CPU)
    assert np.all(np.isfinite(r.f)) and np.all(np.isfinite(r.x))
    assert np.all(r.iterations < 100000)
    prog = _programs(slow, _resolve(5, opts)[0])
    assert prog.bfgs_run.compiled_signatures() == 1  # chunks reuse one compiled program


def test_suspended_line_searches_give_the_same_iterates():
    """``max_evals = 1`` suspends every line search after each trial; the run must be bit-identical."""
    from hifoojax.nonsmooth.bfgs import bfgs_init, bfgs_run
    from hifoojax.nonsmooth.status import RUNNING

    cfg = _resolve(5, dict(maxit=80))[0]
    vg = jax.value_and_grad(cheb_rosen)
    x0 = jnp.asarray(np.random.default_rng(3).uniform(-1, 1, (1, 5)))
    st = jax.vmap(lambda x: bfgs_init(vg, x, cfg))(x0)
    whole = jax.jit(lambda s: bfgs_run(vg, s, jnp.int32(10**6), cfg))(st)
    step = jax.jit(lambda s: bfgs_run(vg, s, jnp.int32(1), cfg, jnp.int32(1)))
    s, steps = st, 0
    while np.asarray(s.status)[0] == RUNNING and steps < 10**4:
        s, steps = step(s), steps + 1
    for name in ("x", "f", "g", "k", "nevals", "status", "dnorm"):
        np.testing.assert_array_equal(np.asarray(getattr(s, name)), np.asarray(getattr(whole, name)), err_msg=name)
    assert steps == int(whole.nevals[0]) - 1  # one trial per step (the first evaluation is the start)
    assert steps > int(whole.k[0])  # so some searches were suspended and resumed


def _slow(f):
    """``f`` plus a negligible term that costs a long serial loop (a slow evaluation of the same function)."""

    def slow(x):
        y = jax.lax.fori_loop(0, 1500000, lambda i, y: jnp.sin(y) + 1e-3, x[0])
        return f(x) + 1e-12 * y

    return slow


def _seconds_per_evaluation(fun, x):
    """Measured wall time of one compiled value-and-gradient of ``fun`` at ``x``: the least of three (a
    measurement inflated by another process made a limit of "three evaluations" hold all ten starts of
    test_time_limit_shorter_than_the_first_evaluations_of_all_starts under the parallel suite)."""
    vg = jax.jit(jax.value_and_grad(fun))
    vg(x)[0].block_until_ready()
    times = []
    for _ in range(3):
        t = time.perf_counter()
        vg(x)[0].block_until_ready()
        times.append(time.perf_counter() - t)
    return min(times)


def test_time_limit_interrupts_a_long_line_search():
    """Every evaluation is slow and the first BFGS step is ~1e9 too long (about 30 bisections per start):
    without suspending line searches, the first iteration alone would take several seconds."""

    slow = _slow(lambda x: 1e9 * jnp.sum(x**2))
    x0 = np.random.default_rng(2).uniform(-1, 1, (3, 4))
    per_eval = _seconds_per_evaluation(slow, x0[0])
    opts = dict(maxit=1000, time_limit=0.5, gradient_sampling=False, lane_batch=1)
    # Compile everything first: one time-limited call alone may end before some programs are compiled
    # (they go on compiling in a worker thread), and on a slow machine the measured call then waited for
    # them and left the third start unevaluated.  The warm call also compiles the lane groups' jitted
    # split and merge (not Programs: not in compile_time).
    from hifoojax.nonsmooth.minimize import precompile

    precompile(slow, 3, 4, **opts)
    minimize(slow, x0, **opts)
    t = time.perf_counter()
    r = minimize(slow, x0, **opts)
    elapsed = time.perf_counter() - t
    # Uninterrupted, the first iteration alone takes about 3 x 30 evaluations; a suspended search
    # returns within a chunk (a few evaluations) of the limit.  Bounds in units of the measured cost,
    # so that a loaded machine slows both sides alike.
    bound = 0.5 + 1.0 + 8 * per_eval
    assert 3 * 25 * per_eval > bound, per_eval
    # Compile time is excluded (it is not interruptible, and not what this test is about): once, in the
    # full suite, this call took 1.95 s against 0.6-0.9 s alone; the cause was not established (the
    # memory-map guard dropping compiled programs between the two calls would explain it).
    assert elapsed - r.compile_time < bound, (elapsed, r.compile_time, per_eval)
    assert np.all(r.status == Status.TIME_LIMIT)
    assert np.all(np.isfinite(r.f)) and np.all(r.f <= np.array([float(slow(jnp.asarray(x))) for x in x0]))


def test_chunked_run_with_one_trial_per_step_matches_unchunked(monkeypatch):
    """A time limit makes ``minimize`` run in chunks; with a tiny chunk aim every step makes one line-search
    trial.  The lanes must still stop at ``maxit`` iterations (not at ``maxit`` steps) with the same result."""
    import importlib

    mod = importlib.import_module("hifoojax.nonsmooth.minimize")
    x0 = np.random.default_rng(5).uniform(-1, 1, (3, 5))
    opts = dict(maxit=40, gradient_sampling=False)
    whole = minimize(cheb_rosen, x0, **opts)
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)
    chunked = minimize(cheb_rosen, x0, time_limit=600.0, **opts)
    assert set(np.asarray(chunked.status).tolist()) <= {int(s) for s in Status}
    assert np.all(chunked.status == whole.status)
    assert np.all(chunked.iterations == whole.iterations) and np.all(chunked.evaluations == whole.evaluations)
    np.testing.assert_array_equal(chunked.x, whole.x)
    assert np.all(whole.evaluations > whole.iterations + 1)  # some searches made several trials


def test_starts_evaluated_in_turns_give_the_states_of_one_call(monkeypatch):
    """With a deadline and serial lanes the starts are first evaluated a few at a time (one per call here);
    the merged states, NaN rows included, must equal those of one call over all starts."""
    import importlib

    mod = importlib.import_module("hifoojax.nonsmooth.minimize")
    x0 = np.random.default_rng(7).uniform(-1, 1, (4, 5))
    x0[2] = np.nan
    prog = _programs(cheb_rosen, _resolve(5, dict(lane_batch=1))[0])
    ones = jnp.ones(x0.shape)
    init = lambda Z: prog.bfgs_init(Z, ones, ())  # noqa: E731
    whole, _, started_all = mod._init_lanes(init, x0, None, 0.0, True)
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)
    turns, _, started = mod._init_lanes(init, x0, time.perf_counter() + 600.0, 0.0, True)
    assert started.all() and started_all.all()
    for a, b in zip(jax.tree_util.tree_leaves(turns), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(turns.status)[2] == Status.NONFINITE_START
    # and a whole chunked serial run matches the unchunked one
    opts = dict(maxit=40, gradient_sampling=False, lane_batch=1)
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 0.2)
    plain = minimize(cheb_rosen, x0, **opts)
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)
    chunked = minimize(cheb_rosen, x0, time_limit=600.0, **opts)
    np.testing.assert_array_equal(chunked.x, plain.x)
    np.testing.assert_array_equal(chunked.status, plain.status)
    np.testing.assert_array_equal(chunked.evaluations, plain.evaluations)


def test_time_limit_shorter_than_the_first_evaluations_of_all_starts(monkeypatch):
    """Ten starts of a slow function, a limit of about three evaluations: the starts the clock did not
    reach are reported TIME_LIMIT, unevaluated (f NaN, 0 evaluations), instead of all being evaluated
    first (ten evaluations past the limit)."""
    import importlib

    mod = importlib.import_module("hifoojax.nonsmooth.minimize")

    slow = _slow(lambda x: jnp.sum(jnp.abs(x)))
    x0 = np.random.default_rng(4).uniform(-1, 1, (10, 3))
    per_eval = _seconds_per_evaluation(slow, x0[0])
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)  # one start per call, as on a plant where one evaluation is slow
    opts = dict(maxit=1000, gradient_sampling=False, lane_batch=1)
    # compile both programs, then stop at the first report (a short time limit instead would leave a slow
    # compilation running past it, and the timed run below would wait for it: no start evaluated)
    minimize(slow, x0, progress=lambda ev: True, **opts)
    limit = 3 * per_eval
    t = time.perf_counter()
    r = minimize(slow, x0, time_limit=limit, **opts)
    elapsed = time.perf_counter() - t - r.compile_time
    assert elapsed < limit + 3 * per_eval + 1.0, (elapsed, per_eval)
    reached = r.evaluations > 0
    assert reached[0] and not reached.all(), r.evaluations
    assert np.all(r.status == Status.TIME_LIMIT)
    assert np.all(np.isnan(r.f[~reached])) and np.all(np.isfinite(r.f[reached]))
    np.testing.assert_array_equal(r.x[~reached], x0[~reached])
    assert r.best in np.flatnonzero(reached)


def test_progress_returning_true_stops_the_run(monkeypatch):
    """A progress callback that returns True ends the run between chunks, like a time limit."""
    x0 = np.random.default_rng(8).uniform(-1, 1, (2, 5))
    calls = []

    def stop_at_second_report(ev):
        calls.append(ev)
        return len(calls) >= 2

    plain = minimize(cheb_rosen, x0, maxit=1000, gradient_sampling=False, lane_batch=1)
    import importlib

    mod = importlib.import_module("hifoojax.nonsmooth.minimize")
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)  # one step per chunk: many reports
    r = minimize(cheb_rosen, x0, maxit=1000, gradient_sampling=False, lane_batch=1, progress=stop_at_second_report)
    assert len(calls) == 2
    assert np.all(r.status == Status.TIME_LIMIT)
    assert np.all(r.iterations < plain.iterations)
    assert np.all(np.isfinite(r.f)) and np.all(r.f <= np.array([float(cheb_rosen(jnp.asarray(x))) for x in x0]))


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("phase", ["bfgs", "gs"])
def test_ctrl_c_raises_interrupted_with_the_points_reached(monkeypatch, workers, phase):
    """Ctrl-C (a KeyboardInterrupt at a report, where a real one lands: between chunks) raises Interrupted,
    a KeyboardInterrupt, whose result holds each start's point so far: f(x) is its value, never above
    f(x0), the starts still running say INTERRUPTED, and in the BFGS phase no gradient sampling starts."""
    import importlib

    mod = importlib.import_module("hifoojax.nonsmooth.minimize")
    monkeypatch.setattr(mod, "_CHUNK_SECONDS", 1e-12)  # one step per chunk: many reports
    x0 = np.random.default_rng(8).uniform(-1, 1, (3, 5))
    seen = []

    def interrupt(ev):
        seen.append(ev["phase"])
        if ev["phase"] == phase and seen.count(phase) == 3:
            raise KeyboardInterrupt

    opts = dict(maxit=60, normtol=1e-10, gs_maxit=50, lane_batch=1, workers=workers)
    with pytest.raises(Interrupted) as info:
        minimize(cheb_rosen, x0, progress=interrupt, **opts)
    assert isinstance(info.value, KeyboardInterrupt)
    r = info.value.result
    assert r.x.shape == x0.shape and r.f.shape == (3,)
    assert Status.INTERRUPTED in set(r.status.tolist())
    f0 = np.array([float(cheb_rosen(jnp.asarray(x))) for x in x0])
    fx = np.array([float(cheb_rosen(jnp.asarray(x))) for x in r.x])
    np.testing.assert_allclose(r.f, fx, rtol=1e-12)
    assert np.all(r.f <= f0)
    assert (seen.count("gs") == 0) if phase == "bfgs" else (seen.count("gs") == 3)
    if phase == "gs":  # the BFGS end points were improved on, or kept
        done = minimize(cheb_rosen, x0, gradient_sampling=False, **opts)
        assert np.all(r.f <= done.f)


def test_a_lane_scale_is_a_change_of_coordinates():
    """``scale`` makes lane b minimize ``z -> f(scale[b] * z)``: the same iterates, certificate and
    evaluation counts as that function run alone, and the lanes do not affect each other."""
    s = 10.0 ** np.linspace(-1.5, 1.5, 5)
    x0 = np.random.default_rng(3).uniform(-1, 1, (2, 5))
    opts = dict(maxit=60, gs_maxit=5, normtol=1e-8)
    both = minimize(cheb_rosen, x0, scale=np.stack([np.ones(5), s]), **opts)
    plain = minimize(cheb_rosen, x0[0], **opts)
    s_j = jnp.asarray(s)
    alone = minimize(lambda z: cheb_rosen(s_j * z), x0[1] / s, **opts)
    np.testing.assert_allclose(both.x[0], plain.x[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(both.x[1], s * alone.x[0], rtol=1e-9, atol=1e-12)  # (x0 / s * s is not x0 to the bit)
    np.testing.assert_allclose(both.f, [plain.f[0], alone.f[0]], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(both.dnorm, [plain.dnorm[0], alone.dnorm[0]], rtol=1e-9, atol=1e-14)
    np.testing.assert_array_equal(both.evaluations, [plain.evaluations[0], alone.evaluations[0]])
    # the scaled lane really takes another path
    assert not np.allclose(both.x[1], plain.x[0]) or both.evaluations[1] != both.evaluations[0]
    with pytest.raises(ValueError, match="scale must have shape"):
        minimize(cheb_rosen, x0, scale=np.ones(4))
    with pytest.raises(ValueError, match="positive"):
        minimize(cheb_rosen, x0, scale=-np.ones(5))


def test_a_compilation_past_the_time_limit_is_not_awaited(monkeypatch):
    """Under time_limit, minimize does not wait for a compilation that ends past the deadline (XLA cannot
    be interrupted): the run stops as at the deadline, every start TIME_LIMIT and not evaluated, and the
    compilation goes on in a worker thread, so that a later call finds the program."""
    from hifoojax import _compiled

    original = _compiled.Program._compile

    def slow(self, args):
        time.sleep(2.0)
        return original(self, args)

    monkeypatch.setattr(_compiled.Program, "_compile", slow)

    def shifted_sphere(x):  # a function object of its own: no compiled program exists for it
        return jnp.sum((x - 0.25) ** 2)

    r = minimize(shifted_sphere, np.ones((2, 3)), time_limit=0.2, gradient_sampling=False)
    assert np.all(r.status == Status.TIME_LIMIT)
    assert np.all(np.isnan(r.f)) and np.all(r.evaluations == 0)
    # the compilation goes on in a thread the interpreter waits for at exit (a daemon thread still in
    # XLA's compiler when the process ends aborts it: exit -6, "FATAL: exception not rethrown")
    workers = [t for t in threading.enumerate() if t.name == "hifoojax-compile-deadline"]
    assert workers and not any(t.daemon for t in workers)
    monkeypatch.setattr(_compiled.Program, "_compile", original)
    later = minimize(shifted_sphere, np.ones((2, 3)), gradient_sampling=False)
    np.testing.assert_allclose(later.x, 0.25, atol=1e-6)


def test_gs_start_best_samples_only_from_the_best_uncertified_start():
    """gs_start="best" (HANSO; hifoo's polish_gs_start default): gradient sampling from the lowest uncertified BFGS end
    point only, the other starts keep their BFGS results; "all" samples from every uncertified one."""
    x0 = np.random.default_rng(5).uniform(-1, 1, (6, 5))
    opts = dict(maxit=30, normtol=1e-8, evaldist=1e-4, gs_maxit=5)
    bfgs = minimize(cheb_rosen, x0, gradient_sampling=False, **opts)
    uncertified = np.isin(bfgs.status, [Status.MAX_ITERATIONS, Status.LINESEARCH_FAILED, Status.NOT_DESCENT])
    uncertified &= bfgs.dnorm > opts["normtol"]
    assert uncertified.sum() >= 2  # (otherwise the test shows nothing)
    best = int(np.argmin(np.where(uncertified, bfgs.f, np.inf)))
    r_best = minimize(cheb_rosen, x0, gs_start="best", **opts)
    r_all = minimize(cheb_rosen, x0, gs_start="all", **opts)
    others = np.arange(6) != best
    np.testing.assert_array_equal(r_best.evaluations[others], bfgs.evaluations[others])
    np.testing.assert_array_equal(r_best.x[others], bfgs.x[others])
    assert r_best.evaluations[best] > bfgs.evaluations[best] and r_best.f[best] <= bfgs.f[best]
    assert np.all(r_all.evaluations[uncertified] > bfgs.evaluations[uncertified])
    np.testing.assert_array_equal(r_all.evaluations[~uncertified], bfgs.evaluations[~uncertified])


def test_gs_within_samples_only_from_the_starts_near_the_best():
    """gs_within (with gs_start="all"): gradient sampling from the uncertified BFGS end points with
    f <= f_min + gs_within |f_min|; each of them gets exactly the lane it gets with "all", the others keep
    their BFGS results; negative and invalid margins are rejected."""
    x0 = np.random.default_rng(5).uniform(-1, 1, (6, 5))
    opts = dict(maxit=30, normtol=1e-8, evaldist=1e-4, gs_maxit=5)
    bfgs = minimize(cheb_rosen, x0, gradient_sampling=False, **opts)
    uncertified = np.isin(bfgs.status, [Status.MAX_ITERATIONS, Status.LINESEARCH_FAILED, Status.NOT_DESCENT])
    uncertified &= bfgs.dnorm > opts["normtol"]
    f_min = bfgs.f.min()
    ratio = np.sort((bfgs.f[uncertified] - f_min) / abs(f_min))
    assert ratio.size >= 3 and ratio[-1] > ratio[0]  # (otherwise the test shows nothing)
    within = 0.5 * (ratio[0] + ratio[-1])  # a margin that keeps some uncertified starts and drops others
    near = uncertified & (bfgs.f <= f_min + within * abs(f_min))
    assert near.any() and (uncertified & ~near).any()
    r = minimize(cheb_rosen, x0, gs_within=within, **opts)
    r_all = minimize(cheb_rosen, x0, **opts)
    np.testing.assert_array_equal(r.x[near], r_all.x[near])
    np.testing.assert_array_equal(r.evaluations[near], r_all.evaluations[near])
    assert np.all(r.evaluations[near] > bfgs.evaluations[near])
    np.testing.assert_array_equal(r.x[~near], bfgs.x[~near])
    np.testing.assert_array_equal(r.evaluations[~near], bfgs.evaluations[~near])
    for bad in (-0.1, float("nan"), "x"):
        with pytest.raises(ValueError, match="gs_within"):
            minimize(cheb_rosen, x0, gs_within=bad, **opts)


def test_lane_groups_split_and_merge_one_lane_each():
    from hifoojax.nonsmooth.lane_groups import LaneGroups, group_count

    g = LaneGroups(3, 2)
    assert g.workers == 2 and LaneGroups(2, 8).workers == 2
    tree = {"a": jnp.arange(3.0), "b": jnp.arange(6).reshape(3, 2)}
    parts = g.split(tree)
    assert [p["a"].tolist() for p in parts] == [[0.0], [1.0], [2.0]]  # group i is lane i
    assert len(parts) == 3 and parts[1]["b"].shape == (1, 2)
    np.testing.assert_array_equal(parts[1]["a"], [1.0])
    back = g.merge(parts)
    np.testing.assert_array_equal(back["b"], tree["b"])
    assert back["b"].dtype == tree["b"].dtype
    assert group_count(None, 10, serial=False) == 1  # vmapped lanes are one program call
    assert group_count(8, 3, serial=True) == 3 and group_count(1, 10, serial=True) == 1
    for lanes, workers in ((0, 2), (3, 0)):
        with pytest.raises(ValueError):
            LaneGroups(lanes, workers)


def test_one_program_serves_every_batch_size():
    """lane_batch=1: every program runs one start per call, so a start alone gives bitwise what it gets in
    a batch of five (gradient sampling included), and runs with different batch sizes share one compiled
    executable per program."""
    def fun(x):  # a function object of its own: programs compiled here only
        return cheb_rosen(x)

    x0 = np.random.default_rng(3).uniform(-1, 1, (5, 5))
    opts = dict(maxit=40, normtol=1e-8, evaldist=1e-4, gs_maxit=4, lane_batch=1, workers=2)
    batch = minimize(fun, x0, key=jax.random.PRNGKey(1), **opts)
    assert np.any(batch.evaluations > 41)  # some start sampled
    for i in (0, 3):
        alone = minimize(fun, x0[i], key=jax.random.PRNGKey(1), **opts)
        for field in ("x", "f", "status", "dnorm", "evaldist", "iterations", "evaluations"):
            np.testing.assert_array_equal(getattr(alone, field)[0], getattr(batch, field)[i], err_msg=field)
    minimize(fun, x0[:2], key=jax.random.PRNGKey(1), **opts)
    progs = _programs(fun, _resolve(5, opts)[0])
    names = ("bfgs_init", "bfgs_run", "gs_init", "gs_propose", "gs_samples", "gs_update", "gs_run")
    counts = {name: getattr(progs, name).compiled_signatures() for name in names}
    # (one lane per call samples in two parts, see test_samples_in_two_parts_give_the_iterates_of_one_batch)
    assert counts == {"bfgs_init": 1, "bfgs_run": 1, "gs_init": 1, "gs_propose": 1, "gs_samples": 1,
                      "gs_update": 1, "gs_run": 0}, counts


def test_samples_in_two_parts_give_the_iterates_of_one_batch():
    """lane_batch=1 evaluates a gradient-sampling iteration's samples in two parts (the second padded:
    n = 5 gives ngrad - 1 = 9 samples), on a helper thread when a core is spare (workers=2, one start), else
    one after the other: the iterates are those of the vmapped run that evaluates all samples at once."""
    x0 = np.random.default_rng(4).uniform(-1, 1, (3, 5))
    opts = dict(maxit=40, normtol=1e-8, evaldist=1e-4, gs_maxit=6, key=jax.random.PRNGKey(2))
    whole = minimize(cheb_rosen, x0, lane_batch=None, **opts)
    assert np.any(whole.evaluations > 41)  # some start sampled
    parts = minimize(cheb_rosen, x0, lane_batch=1, workers=1, **opts)
    for field in ("status", "iterations"):
        np.testing.assert_array_equal(getattr(parts, field), getattr(whole, field), err_msg=field)
    np.testing.assert_allclose(parts.x, whole.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(parts.f, whole.f, rtol=1e-12, atol=1e-14)
    for i in range(3):  # one start alone: its second part on the helper thread
        helped = minimize(cheb_rosen, x0[i], lane_batch=1, workers=2, **opts)
        np.testing.assert_array_equal(helped.x[0], parts.x[i])
        np.testing.assert_array_equal(helped.evaluations[0], parts.evaluations[i])


@pytest.mark.parametrize("limit", [None, 30.0])
def test_lane_groups_on_threads_give_the_iterates_of_one_thread(limit):
    """workers = 2 or 3 threads (taking the five starts one at a time) give bitwise the results of one thread,
    gradient sampling from every start included; with a time limit the runs are chunked."""
    x0 = np.random.default_rng(3).uniform(-1, 1, (5, 5))
    opts = dict(maxit=40, normtol=1e-8, evaldist=1e-4, gs_maxit=4, lane_batch=1, time_limit=limit)
    one = minimize(cheb_rosen, x0, key=jax.random.PRNGKey(1), workers=1, **opts)
    assert np.any(one.evaluations > 41)  # (some start sampled, or the test shows less)
    for w in (2, 3):
        r = minimize(cheb_rosen, x0, key=jax.random.PRNGKey(1), workers=w, **opts)
        for field in ("x", "f", "status", "dnorm", "evaldist", "iterations", "evaluations", "best"):
            np.testing.assert_array_equal(getattr(r, field), getattr(one, field), err_msg=f"workers={w} {field}")


def test_workers_option_is_validated():
    with pytest.raises(ValueError, match="workers"):
        minimize(cheb_rosen, np.zeros((2, 3)), workers=0, lane_batch=1)


def _max_residual_problem():
    """``x -> max |A x - b| + 0.1 ||x||^2`` for seeded ``A (12, 4)``, ``b (12,)``: nonsmooth, bounded below."""
    A = jnp.asarray(np.random.default_rng(1).standard_normal((12, 4)))
    b = jnp.asarray(np.random.default_rng(2).standard_normal(12))
    return lambda x: jnp.max(jnp.abs(A @ x - b)) + 0.1 * jnp.sum(x ** 2)


def test_lower_bounds_keep_the_iterates():
    """With ``lower_bounds=True`` a line-search trial may get any value in ``[bound, f(x)]`` once
    ``f(x) >= bound``.  The most adversarial such function (it returns ``bound`` itself and a zero
    gradient) must leave the iterates, values and counts of the exact run unchanged."""
    exact = _max_residual_problem()
    calls = []

    def bounded(x, bound=jnp.inf):
        f = exact(x)
        jax.debug.callback(lambda bd, v: calls.append((float(bd), float(v))), bound, f)
        return jnp.where(f >= bound, jax.lax.stop_gradient(bound) + 0.0 * jnp.sum(x), f)

    x0 = np.random.default_rng(3).standard_normal((3, 4))
    opts = dict(maxit=60, normtol=1e-8, gs_maxit=5, lane_batch=1, workers=1)
    want = minimize(exact, x0, **opts)
    got = minimize(bounded, x0, lower_bounds=True, **opts)
    # (two compiled programs: equal decisions, values equal up to XLA's rounding)
    for field in ("status", "iterations", "evaluations"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    np.testing.assert_allclose(got.x, want.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.f, want.f, rtol=1e-12)
    stopped = [c for c in calls if np.isfinite(c[0]) and c[1] >= c[0]]
    assert stopped, "no trial was above its bound: the test does not exercise the option"


def test_sample_lower_bounds_keep_the_iterates():
    """With ``sample_lower_bounds=True`` the gradient-sampling points are evaluated with
    ``bound = -SAMPLE_BOUND`` and may get any lower bound of ``f``: only their gradients enter the bundle.
    A function that returns a value far below ``f`` there (with the exact gradient) must leave the
    iterates, values and counts of the exact run unchanged, and the samples must be the calls that
    received the bound."""
    from hifoojax.nonsmooth.gradsamp import SAMPLE_BOUND

    exact = _max_residual_problem()
    calls = []

    def bounded(x, bound=jnp.inf):
        f = exact(x)
        jax.debug.callback(lambda bd: calls.append(float(bd)), bound)
        return jnp.where(bound <= -SAMPLE_BOUND, f - 1e3 - jax.lax.stop_gradient(f), f)  # (value low, gradient exact)

    x0 = np.random.default_rng(3).standard_normal((3, 4))
    opts = dict(maxit=60, normtol=1e-8, gs_maxit=5, lane_batch=1, workers=1)
    want = minimize(exact, x0, **opts)
    got = minimize(bounded, x0, sample_lower_bounds=True, **opts)
    for field in ("status", "iterations", "evaluations"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    np.testing.assert_allclose(got.x, want.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.f, want.f, rtol=1e-12)
    sampled = [c for c in calls if c == -SAMPLE_BOUND]
    assert sampled and all(c in (-SAMPLE_BOUND, np.inf) for c in calls)  # (no trial bounds without lower_bounds)


def test_gs_unless_fvalquit_skips_sampling_once_a_start_reached_the_target():
    """``gs_unless_fvalquit``: once some start is below ``fvalquit``, no start samples (HIFOO's stage 1
    samples only when no start is stable).  Chebyshev-Rosenbrock in 5 variables, 15 BFGS iterations:
    the start near the minimizer reaches ``f < 1e-3``, the far one needs gradient sampling for it."""
    x0 = np.array([[1.0, 1.0, 1.0, 1.01, 1.0], [-1.5, 3.0, -2.0, 0.5, 2.0]])
    opts = dict(fvalquit=1e-3, maxit=15, normtol=1e-8, gs_maxit=5, lane_batch=1, workers=1)
    plain = minimize(cheb_rosen, x0, **opts)
    skipped = minimize(cheb_rosen, x0, gs_unless_fvalquit=True, **opts)
    assert list(plain.status) == [Status.FVALQUIT, Status.FVALQUIT]  # the far start got there by sampling
    assert list(skipped.status) == [Status.FVALQUIT, Status.MAX_ITERATIONS]
    bfgs_only = minimize(cheb_rosen, x0, gradient_sampling=False, **opts)
    for field in ("x", "f", "status", "iterations", "evaluations"):
        np.testing.assert_array_equal(getattr(skipped, field), getattr(bfgs_only, field))
    alone = minimize(cheb_rosen, x0[1], gs_unless_fvalquit=True, **opts)  # no start reached it: it samples
    np.testing.assert_array_equal(alone.f, plain.f[1:])


@pytest.mark.parametrize("lane_batch", [1, None])
def test_race_stops_the_far_starts_and_keeps_the_iterates_of_the_others(lane_batch):
    """race_after=K, race_within=w: after K BFGS iterations the starts above f_min + w |f_min| stop
    (RACE_LOST, at their iterate K, no gradient sampling); the others give bitwise the run without race."""
    x0 = np.random.default_rng(3).uniform(-1, 1, (6, 5))
    opts = dict(maxit=60, normtol=1e-8, evaldist=1e-4, gs_maxit=4, lane_batch=lane_batch,
                key=jax.random.PRNGKey(1), history=True)
    free = minimize(cheb_rosen, x0, **opts)
    raced = minimize(cheb_rosen, x0, race_after=20, race_within=0.5, **opts)
    at_K = free.history[:, 19]  # f after iteration 20
    f_min = at_K.min()
    lost = at_K > f_min + 0.5 * abs(f_min)
    assert lost.any() and not lost.all()
    np.testing.assert_array_equal(raced.status == Status.RACE_LOST, lost)
    np.testing.assert_array_equal(raced.f[lost], at_K[lost])
    assert np.all(raced.iterations[lost] == 20)
    for field in ("x", "f", "status", "iterations", "evaluations"):
        np.testing.assert_array_equal(getattr(raced, field)[~lost], getattr(free, field)[~lost], err_msg=field)
    assert raced.evaluations.sum() < free.evaluations.sum()


@pytest.mark.parametrize("lane_batch", [1, None])
def test_gs_stall_ends_a_radius_after_iterations_without_progress(lane_batch):
    """gs_stall=k ends a gradient-sampling radius once its last k iterations together lowered f by at most
    gs_stall_rtol |f|.  On f >= 0, rtol=1 counts no iteration as progress, so every radius lasts k iterations:
    bitwise the run with gs_maxit=k.  With rtol=0 and k >= gs_maxit it never triggers: bitwise the run without
    it.  A moderate rtol ends radii earlier than HANSO's rule, at a value within that tolerance's reach."""
    x0 = np.random.default_rng(5).uniform(-1, 1, (4, 5))
    opts = dict(maxit=25, normtol=1e-12, evaldist=1e-4, lane_batch=lane_batch, key=jax.random.PRNGKey(3))
    fields = ("x", "f", "status", "iterations", "evaluations", "dnorm")
    free = minimize(cheb_rosen, x0, gs_maxit=30, **opts)
    never = minimize(cheb_rosen, x0, gs_maxit=30, gs_stall=30, gs_stall_rtol=0.0, **opts)
    for field in fields:
        np.testing.assert_array_equal(getattr(never, field), getattr(free, field), err_msg=field)
    short = minimize(cheb_rosen, x0, gs_maxit=3, **opts)
    stalled = minimize(cheb_rosen, x0, gs_maxit=30, gs_stall=3, gs_stall_rtol=1.0, **opts)
    for field in fields:
        np.testing.assert_array_equal(getattr(stalled, field), getattr(short, field), err_msg=field)
    bfgs = minimize(cheb_rosen, x0, gradient_sampling=False, **opts)
    gs_iterations = free.iterations - bfgs.iterations
    assert np.all(gs_iterations > 9)  # (otherwise the test shows nothing: sampling ran beyond 3 per radius)
    mid = minimize(cheb_rosen, x0, gs_maxit=30, gs_stall=3, gs_stall_rtol=1e-3, **opts)
    assert np.all(mid.iterations <= free.iterations) and np.any(mid.iterations < free.iterations)
    assert np.all(mid.f <= bfgs.f)
    for bad in (dict(gs_stall=-1), dict(gs_stall=1.5), dict(gs_stall_rtol=-1e-3), dict(gs_stall_rtol="x")):
        with pytest.raises(ValueError, match="gs_stall"):
            minimize(cheb_rosen, x0, **bad, **opts)


def test_a_function_that_fails_to_trace_raises_under_a_time_limit():
    # Under a time limit the programs compile on a worker thread; a failure there used to be retried
    # without end (a tracing error inside hifoo's BFGS step kept hj.hifoo("HE1", 0) busy for minutes).
    def bad(x):
        return jnp.sum(x) | object()

    with pytest.raises(TypeError):
        minimize(bad, np.ones((2, 3)), key=jax.random.PRNGKey(0), time_limit=600.0)


def test_certificate_bound_decides_as_the_min_norm_qp():
    """``bfgs._certificate_norm`` skips the QP when a projection bound already exceeds ``normtol``.
    Against Clarabel's min-norm point on random bundles: the value is never above the true norm,
    is the norm itself (to the Wolfe solver's accuracy) whenever it is at most ``normtol``, and
    ``<= normtol`` decides alike."""
    from hifoojax.nonsmooth.bfgs import _certificate_norm
    from hifoojax.nonsmooth.bundle import Bundle
    from hifoojax.nonsmooth.qp import min_norm_in_hull

    rng = np.random.default_rng(7)
    f = jax.jit(_certificate_norm)
    qp = jax.jit(lambda Gt, mask: jnp.sqrt(min_norm_in_hull(Gt, mask).q))
    skipped = exact = 0
    for trial in range(200):
        n, N = int(rng.integers(2, 8)), 10
        k = int(rng.integers(1, N + 1))
        shift = rng.standard_normal(n) * rng.choice([0.0, 0.3, 3.0])
        G = np.zeros((N, n))
        G[:k] = shift + rng.standard_normal((k, n)) * rng.choice([1e-3, 1.0])
        mask = np.arange(N) < k
        direction = rng.standard_normal(n)
        direction /= np.linalg.norm(direction)
        normtol = float(rng.choice([1e-6, 1e-2, 0.5, 2.0]))
        b = Bundle(jnp.zeros((N, n)), jnp.asarray(G), jnp.asarray(mask), jnp.int32(k - 1))
        dn, u = (np.asarray(v) for v in f(b, jnp.asarray(G[k - 1]), jnp.asarray(direction), jnp.asarray(normtol)))
        true = np.sqrt(min_norm_in_hull(G.T, mask, method="clarabel").q)
        wolfe = float(qp(jnp.asarray(G.T), jnp.asarray(mask)))
        assert dn <= true * (1 + 1e-6) + 1e-9
        assert (dn <= normtol) == (wolfe <= normtol)
        assert np.linalg.norm(u) == pytest.approx(1.0)
        if dn <= normtol:  # the QP ran (up to jit-versus-eager rounding)
            assert dn == pytest.approx(wolfe, rel=1e-9, abs=1e-12)
        if abs(dn - wolfe) <= 1e-9 * wolfe + 1e-12:
            exact += 1
        else:
            skipped += 1
    assert skipped >= 20 and exact >= 20, (skipped, exact)


def test_skipping_the_certificate_qp_keeps_the_iterates(monkeypatch):
    """BFGS with the bound test gives bitwise the iterates, statuses and counts of BFGS that solves the
    QP at every iteration (the stopping test decides alike)."""
    from hifoojax.nonsmooth import bfgs
    from hifoojax.nonsmooth.qp import min_norm_in_hull

    A = jnp.asarray(np.random.default_rng(4).standard_normal((15, 5)))
    b = jnp.asarray(np.random.default_rng(5).standard_normal(15))
    x0 = np.random.default_rng(6).standard_normal((3, 5))
    opts = dict(maxit=200, normtol=1e-6, gradient_sampling=False, lane_batch=1, workers=1)
    skipped = []

    def with_bound(x):
        return jnp.max(jnp.abs(A @ x - b)) + 0.05 * jnp.sum(x ** 2)

    got = minimize(with_bound, x0, **opts)
    original = bfgs._certificate_norm

    def always_exact(bundle, g, direction, normtol):
        dn, _ = original(bundle, g, direction, normtol)
        r = min_norm_in_hull(bundle.G.T, bundle.mask)
        jax.debug.callback(lambda a, e: skipped.append(bool(a != e)), dn, jnp.sqrt(r.q))
        return jnp.sqrt(r.q), r.d / jnp.linalg.norm(r.d)

    monkeypatch.setattr(bfgs, "_certificate_norm", always_exact)
    want = minimize(lambda x: with_bound(x), x0, **opts)  # (another function: its own programs)
    for field in ("x", "f", "status", "iterations", "evaluations", "dnorm", "evaldist"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    assert 0 < sum(skipped) < len(skipped), "the bound test must both skip and run the QP here"


def test_weakly_typed_arguments_share_the_strongly_typed_program():
    """A state built from a Python scalar is weakly typed, the same state after a program call is not; the
    two (and a ShapeDtypeStruct signature compiled ahead) must share one executable, not compile twice."""
    from hifoojax._compiled import Program

    prog = Program(lambda x, y: 2.0 * x + y)
    weak = jnp.full((3,), 1.0)
    assert weak.weak_type
    prog.ensure_compiled(jax.ShapeDtypeStruct((3,), jnp.float64, weak_type=True), jax.ShapeDtypeStruct((3,), jnp.float64))
    out = [np.asarray(prog(weak, jnp.ones(3))), np.asarray(prog(jnp.ones(3, jnp.float64), weak))]
    assert prog.compiled_signatures() == 1
    np.testing.assert_array_equal(out[0], 3.0)
    np.testing.assert_array_equal(out[1], 3.0)


def test_optimizer_states_have_no_weakly_typed_floats():
    """The BFGS and gradient-sampling states that precompile() compiles for (jax.eval_shape of their init
    programs) are the states that later calls pass: every float leaf strongly typed (the BFGS history and
    the sampling's dnorm were weak, and hifoo compiled the BFGS run, the proposal and the update twice)."""
    def fun(x):
        return cheb_rosen(x)

    opts = dict(maxit=40, history=True, lane_batch=1)
    cfg = _resolve(5, opts)[0]
    prog = _programs(fun, cfg)
    X = jax.ShapeDtypeStruct((1, 5), jnp.float64)
    states = [jax.eval_shape(prog.bfgs_init._jitted, X, X, ())]
    states.append(jax.eval_shape(prog.gs_init._jitted, X, jax.ShapeDtypeStruct((1,), jnp.float64), X,
                                 jax.ShapeDtypeStruct((2,), jnp.uint32), jax.ShapeDtypeStruct((1,), jnp.bool_), X))
    weak = [leaf for st in states for leaf in jax.tree_util.tree_leaves(st)
            if leaf.weak_type and jnp.issubdtype(leaf.dtype, jnp.inexact)]
    assert weak == []


def test_converged_needs_a_certificate_near_the_returned_point():
    """Gradient sampling keeps its smallest-dnorm sample set, which can be from far back on the path.  On
    Chebyshev-Rosenbrock (n = 4) two starts ended with such a set (dnorm ~1e-12) 0.2-0.3 from where they
    stopped, 2.3 from the minimizer, and were reported CONVERGED; fresh gradients sampled in a box of side
    1e-4 around those points have a min-norm element of ~4e-3.  CONVERGED now needs the certificate's points
    within the largest sampling box around the returned point."""
    X0 = np.random.default_rng(1).standard_normal((4, 4))
    r = minimize(cheb_rosen, X0)
    reach = 0.5 * np.sqrt(4) * 10 * 1e-4  # the largest default radius, 10 evaldist
    for b in range(4):
        if r.status[b] == Status.CONVERGED:
            assert r.evaldist[b] <= reach * (1 + 1e-9) and r.dnorm[b] <= 1e-6
    far = np.flatnonzero(r.evaldist > reach)
    assert far.size >= 2 and np.all(r.status[far] != Status.CONVERGED)
    # ... and those points are not stationary: 400 gradients sampled around each (independent of the run)
    grads = jax.jit(jax.vmap(jax.grad(cheb_rosen)))
    rng = np.random.default_rng(7)
    for b in far[r.f[far] > 1e-4]:
        P = r.x[b] + 1e-4 * (rng.uniform(size=(400, 4)) - 0.5)
        d = np.linalg.norm(_min_norm_clarabel(np.asarray(grads(jnp.asarray(P))).T))
        assert d > 1e-4


def _min_norm_clarabel(G):
    from hifoojax.nonsmooth import min_norm_in_hull

    return min_norm_in_hull(G, method="clarabel").d


def test_minus_infinity_is_unbounded():
    r = minimize(lambda x: jnp.where(x[0] > 3.0, -jnp.inf, -x[0]), np.zeros(1))
    assert r.status[0] == Status.UNBOUNDED and r.f[0] == -np.inf


def test_nonfinite_start_has_no_certificate():
    # finite f at x0, NaN gradient there (d sqrt(u^2)/du at 0 is 0/0)
    r = minimize(lambda x: jnp.abs(x[0] - 1.0) + jnp.sqrt(x[1] ** 2), np.array([[5.0, 0.0], [np.nan, 1.0]]))
    assert np.all(r.status == Status.NONFINITE_START)
    assert np.all(np.isnan(r.dnorm)) and np.all(np.isnan(r.evaldist))


@pytest.mark.parametrize("option,value", [("maxit", 0), ("maxit", True), ("lane_batch", 0), ("lane_batch", 1.7),
                                          ("lane_batch", "x"), ("gs_radii", 1e-3), ("gs_radii", "abc"),
                                          ("fvalquit", "abc"), ("history", "False"), ("gradient_sampling", "no")])
def test_option_values_are_checked(option, value):
    with pytest.raises(ValueError, match=f"option {option} must be"):
        minimize(rosen, np.zeros(2), **{option: value})


def test_inputs_are_checked():
    with pytest.raises(ValueError, match="x0 has no starts"):
        minimize(rosen, np.zeros((0, 2)))
    with pytest.raises(TypeError, match="args must be a tuple"):
        minimize(lambda x, a: rosen(x * a), np.zeros(2), args=jnp.ones(2))


def test_min_norm_without_a_valid_column_is_not_converged():
    from hifoojax.nonsmooth import min_norm_in_hull

    r = min_norm_in_hull(jnp.ones((2, 3)), jnp.zeros(3, bool))
    assert not bool(r.converged)
