"""Driver: batched BFGS, then gradient sampling, then the final certificate."""

from __future__ import annotations

import concurrent.futures
import functools
import math
import threading
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _memory_maps
from .._compiled import CompileTimeout, Program, blocked_seconds, compile_deadline
from .bfgs import bfgs_init, bfgs_run
from .bundle import certificate
from .config import Config, in_lane_coordinates
from .gradsamp import evaluate_samples, gs_init, gs_propose, gs_run, gs_update
from .lane_groups import GroupsInterrupted, LaneGroups, group_count, usable_cores
from .qp import min_norm_in_hull
from .status import RUNNING, Interrupted, Status

_OPTION_DEFAULTS = dict(
    normtol=1e-6, evaldist=1e-4, maxit=1000, ngrad=None, gs_radii=None, gs_maxit=100,
    gradient_sampling=True, gs_start="all", fvalquit=-math.inf, time_limit=None, history=False,
    lbfgs_memory=10, qp_method="jax", gs_ladder=32, lane_batch=None, reserve_evaluations=0.0, workers=None,
    gs_within=math.inf, lower_bounds=False, sample_lower_bounds=False, gs_unless_fvalquit=False, race_after=0,
    race_within=math.inf, gs_stall=0, gs_stall_rtol=0.0,
)


class NonsmoothResult(NamedTuple):
    """Result of :func:`minimize` for ``B`` starts in ``n`` variables (NumPy arrays).

    ``x (B, n)``, ``f (B,)``, ``status (B,)`` (:class:`Status` codes), ``dnorm (B,)``
    and ``evaldist (B,)`` (certificate: ``dnorm`` is the norm of a point of the
    convex hull of gradients at points within ``evaldist`` of ``x``, both
    measured in the lane's coordinates ``x / scale``, see :func:`minimize`),
    ``iterations (B,)`` (BFGS + gradient-sampling iterations), ``evaluations (B,)``
    (function+gradient evaluations), ``best`` (index of the smallest finite f; 0 when
    none is finite, e.g. every start stopped by ``time_limit`` before its first evaluation),
    ``history`` (``(B, maxit)`` f after each BFGS iteration, NaN padded, or None),
    ``history_evaluations`` (``(B, maxit)`` cumulative evaluations at those points,
    or None) and ``compile_time`` (seconds spent compiling or loading compiled
    programs from the persistent cache during this call; the rest is run time).
    """

    x: np.ndarray
    f: np.ndarray
    status: np.ndarray
    dnorm: np.ndarray
    evaldist: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    best: int
    history: np.ndarray | None
    history_evaluations: np.ndarray | None = None
    compile_time: float = 0.0


class _Programs(NamedTuple):
    bfgs_init: Callable
    bfgs_run: Callable
    gs_init: Callable
    gs_run: Callable
    certify: Callable
    # one gradient-sampling iteration in parts (lanes one per call): see _split_gs_run
    gs_propose: Callable
    gs_samples: Callable
    gs_update: Callable


def _programs(fun: Callable, cfg: Config) -> _Programs:
    """:func:`_compiled_programs` for ``cfg`` without its host-side fields: runs that differ only in
    ``gs_start`` or ``gs_within`` (which starts gradient sampling takes, decided on the host) share their
    programs."""
    return _compiled_programs(fun, cfg._replace(gs_start="all", gs_within=math.inf, gs_unless_fvalquit=False,
                                                race_after=0, race_within=math.inf))


@functools.lru_cache(maxsize=32)  # compiled programs: tens of MB each for large problems
def _compiled_programs(fun: Callable, cfg: Config) -> _Programs:
    """Compiled programs for one (fun, config), compiled per batch shape (B, n) and shapes of ``args``.

    ``fun(x, *args)``: the data ``args`` are an argument of every program that
    evaluates ``fun`` (its last one), so one program serves all data of equal shapes.
    """

    def vg(args):
        if not (cfg.lower_bounds or cfg.sample_lower_bounds):
            return jax.value_and_grad(lambda x: fun(x, *args))

        def value_and_grad(x, bound=jnp.inf):  # exact (bound inf) except in line-search trials
            return jax.value_and_grad(lambda x: fun(x, *args, bound=bound))(x)

        return value_and_grad

    def init_all(Z, S, args):
        one = lambda zs: bfgs_init(vg(args), zs[0], cfg, zs[1])  # noqa: E731
        # One start after the other compiles one copy of f like the run loop does; a vmapped
        # evaluation compiles about twice as long (REA2 stage 2: 5.0 s against 2.1 s).
        return jax.vmap(one)((Z, S)) if cfg.lane_batch is None else jax.lax.map(one, (Z, S))

    keep = _SIGNATURES_PER_PROGRAM
    return _Programs(
        bfgs_init=Program(init_all, max_signatures=keep),
        bfgs_run=Program(lambda s, budget, max_evals, args: bfgs_run(vg(args), s, budget, cfg, max_evals),
                         max_signatures=keep),
        gs_init=Program(jax.vmap(lambda x, f, g, key, a, sc: gs_init(x, f, g, key, a, cfg, sc),
                                 in_axes=(0, 0, 0, None, 0, 0)), max_signatures=keep),
        gs_run=Program(lambda s, budget, args: gs_run(vg(args), s, budget, cfg), max_signatures=keep),
        certify=_CERTIFY,
        gs_propose=Program(jax.vmap(lambda s: gs_propose(s, cfg)), max_signatures=keep),
        gs_samples=Program(lambda x, g, sc, P, args: jax.vmap(
            lambda x, g, sc, P: evaluate_samples(in_lane_coordinates(vg(args), sc), x, g, P, cfg))(x, g, sc, P),
            max_signatures=keep),
        gs_update=Program(lambda s, key, X, G, nev, args: jax.vmap(
            lambda s, key, X, G, nev: gs_update(vg(args), s, key, X, G, nev, cfg))(s, key, X, G, nev),
            max_signatures=keep),
    )


def _sample_split(cfg: Config) -> int:
    """Rows of each of the two parts a gradient-sampling iteration's ``ngrad - 1`` samples are evaluated in
    (lanes one per call; the second part is padded to this size)."""
    m = cfg.ngrad - 1
    return (m + 1) // 2


def _split_gs_run(prog: _Programs, args, cfg: Config, spare_workers: int):
    """``(run, close)``: ``run(states, budget)`` does ``budget`` gradient-sampling iterations of one-lane
    ``states``, each as ``gs_propose``, the samples in two parts of :func:`_sample_split` rows, and
    ``gs_update``.

    With ``spare_workers > 0`` (a core no other lane uses: one start sampling
    on a two-core machine) the second part runs on a helper thread while this
    one evaluates the first, so an iteration costs about half the samples.
    The parts are the same with or without the helper (a sample's value does
    not depend on the others evaluated beside it), so the iterates do not
    depend on the threads.  The first iteration runs both parts here, so that
    any compilation happens on this thread (under its compile deadline).
    """
    m, h = cfg.ngrad - 1, _sample_split(cfg)
    pool = concurrent.futures.ThreadPoolExecutor(1, "hifoojax-samples") if spare_workers > 0 and m > 1 else None
    warm = threading.Event()

    def samples(states, P):
        return jax.block_until_ready(prog.gs_samples(states.x, states.g, states.scale, P, args))

    def run(states, budget):
        for _ in range(int(np.max(np.asarray(budget)))):
            if not np.any(np.asarray(states.status) == RUNNING):
                break
            key, P = prog.gs_propose(states)
            P = np.asarray(P)
            parts = [P[:, :h]]
            if m > h:
                rest = P[:, h:]
                parts.append(np.concatenate([rest, np.repeat(rest[:, -1:], h - rest.shape[1], axis=1)], axis=1))
            if pool is not None and warm.is_set():
                second = pool.submit(samples, states, parts[1])
                outs = [samples(states, parts[0]), second.result()]
            else:
                outs = [samples(states, part) for part in parts]
                warm.set()
            Xs = np.concatenate([np.asarray(o[0]) for o in outs], axis=1)[:, :m]
            gs = np.concatenate([np.asarray(o[1]) for o in outs], axis=1)[:, :m]
            nev = np.asarray(outs[0][2])
            if len(outs) > 1:  # (the padding rows are not counted)
                nev = nev + np.asarray(outs[1][2]) // h * (m - h)
            x, g = np.asarray(states.x), np.asarray(states.g)
            X, G = np.concatenate([x[:, None], Xs], axis=1), np.concatenate([g[:, None], gs], axis=1)
            states = prog.gs_update(states, key, X, G, nev.astype(np.int32), args)
        return states

    def close():
        if pool is not None:
            pool.shutdown(wait=True)

    return run, close


#: Executables kept per program (least recently used dropped first): one per batch shape and data
#: shape, tens of MB each for large plants, and a sweep over many plants would otherwise keep them all.
_SIGNATURES_PER_PROGRAM = 8


# The certificate QP depends on shapes only: one program serves every function (stage 1 and 2).
_CERTIFY = Program(jax.vmap(certificate))
_memory_maps.register_cache(_CERTIFY.clear)
_memory_maps.register_cache(_compiled_programs.cache_clear)


_NO_BOUND = np.iinfo(np.int32).max
_CHUNK_SECONDS = 0.2  # aim of one chunk between two clock checks


class _StoppedStates(KeyboardInterrupt):
    """Ctrl-C during :func:`_drive`: ``states`` are the solver states after the last chunk that ended."""

    def __init__(self, states):
        super().__init__()
        self.states = states


def _drive(run: Callable, states, running: Callable, total: int, deadline: float | None,
           report: Callable | None = None, *, eval_seconds: float | None = None, serial: bool = False,
           resumable: bool = False, step_seconds: float | None = None):
    """Run ``run(states, budgets[, max_evals])`` to completion, in chunks when there is a deadline or a report.

    ``budgets (B,)`` are the steps each lane may make in one call (0: the lane
    waits).  ``total`` bounds the steps of a non-resumable run; a resumable run
    goes on until no lane is running (its lanes stop themselves after
    ``maxit`` iterations).  Budgets are traced, so chunks reuse one compiled
    program.  Chunk sizes adapt to aim at ``_CHUNK_SECONDS`` (or less than the
    remaining time).  With ``resumable`` (BFGS) each step also gets
    ``max_evals``, sized from ``eval_seconds`` (one evaluation of one lane), and
    when the lanes run one after the other (``serial``) and one trial of all
    of them would exceed the aim, a chunk runs one lane at a time in turn: a
    chunk then costs about one evaluation.  A suspended line search resumes
    with the same trials, so none of this changes the iterates.  Without
    ``resumable`` (gradient sampling) a step is indivisible: the run stops
    before a step expected (``step_seconds``, then the measured time per step)
    to end past the deadline.  ``report(states)`` is called after every chunk;
    if it returns True the run stops as if the time were up.
    Returns ``(states, timed_out)``; Ctrl-C raises :class:`_StoppedStates` with
    the states after the last chunk that ended (no buffer is donated, so
    those of the chunk before stay valid whenever the signal lands).
    """
    latest = [states]
    try:
        return _drive_chunks(run, latest, running, total, deadline, report, eval_seconds=eval_seconds,
                             serial=serial, resumable=resumable, step_seconds=step_seconds)
    except KeyboardInterrupt:
        raise _StoppedStates(latest[0]) from None


def _drive_chunks(run, latest: list, running, total, deadline, report, *, eval_seconds, serial, resumable,
                  step_seconds):
    """The loop of :func:`_drive` from the states ``latest[0]``, which it replaces by those of every chunk that
    ends."""
    states = latest[0]
    B = int(np.shape(running(states))[0])

    def call(states, budgets, max_evals):
        b = jnp.asarray(budgets, jnp.int32)
        return run(states, b, jnp.int32(max_evals)) if resumable else run(states, b)

    if deadline is None and report is None:
        return call(states, np.full(B, total), _NO_BOUND), False
    deadline = math.inf if deadline is None else deadline
    max_evals, one_lane_at_a_time = _NO_BOUND, False
    if resumable and eval_seconds is not None and eval_seconds > 0:
        one_lane_at_a_time = serial and eval_seconds * B > _CHUNK_SECONDS
        lanes_per_trial = 1 if one_lane_at_a_time else B
        max_evals = int(np.clip(_CHUNK_SECONDS / (eval_seconds * lanes_per_trial), 1, _NO_BOUND))
    chunk, done, turn = 1, 0, 0
    per_step = step_seconds
    while True:
        # A resumable step may be part of an iteration: there the lanes end themselves (maxit).
        if not np.any(np.asarray(running(states))) or (done >= total and not resumable):
            return states, False
        remaining = deadline - time.perf_counter()
        if remaining <= 0 or (not resumable and per_step is not None and per_step > remaining):
            return states, True
        if one_lane_at_a_time and eval_seconds > remaining:
            return states, True  # even one trial would end past the deadline
        if done:
            chunk = int(np.clip(min(_CHUNK_SECONDS, 0.5 * remaining) / per_step, 1,
                                _NO_BOUND if resumable else total - done))
        budgets = np.full(B, chunk)
        if one_lane_at_a_time:  # the next running lane, in turn
            live = np.flatnonzero(np.asarray(running(states)))
            lane = int(live[np.searchsorted(live, turn) % live.size])
            budgets = np.where(np.arange(B) == lane, chunk, 0)
            turn = lane + 1
        t = time.perf_counter()
        states = jax.block_until_ready(call(states, budgets, max_evals))
        latest[0] = states
        per_step = max((time.perf_counter() - t) / chunk, 1e-7)
        done += chunk
        if report is not None and report(states) is True:
            return states, True  # the caller asked to stop (see minimize's progress)


def _init_lanes(init: Callable, x0: np.ndarray, deadline: float | None, reserve: float, serial: bool):
    """BFGS initial states of the starts ``x0 (B, n)``: ``(states, eval_seconds, started (B,))``.

    ``eval_seconds`` is the measured cost of one evaluation of one start
    (compile time excluded).  Without a deadline, or with vmapped lanes, every
    start is evaluated in one call.  With a deadline and lanes that run one
    after the other, the first call evaluates one start (to measure the cost),
    later calls as many as fit in one chunk, and the clock is checked between
    calls (leaving ``reserve`` evaluations of time): on a large plant, where one
    evaluation takes seconds, the first evaluations of ten starts no longer
    run past the limit together.  The other rows of a call are NaN, which
    ``bfgs_init`` does not evaluate, and each start's state is its own, so
    the states are those of a single call.  Starts not reached have
    ``started`` False (and the NONFINITE_START state of a NaN row).
    """
    B = x0.shape[0]
    finite = np.all(np.isfinite(x0), axis=1)
    todo = np.flatnonzero(finite)

    def timed(X):
        t, c0 = time.perf_counter(), blocked_seconds()
        st = jax.block_until_ready(init(jnp.asarray(X)))
        return st, max(time.perf_counter() - t - (blocked_seconds() - c0), 0.0)

    if deadline is None or not serial or todo.size <= 1:
        st, dt = timed(x0)
        return st, dt / max(todo.size, 1), np.ones(B, bool)
    started = ~finite  # the non-finite rows are set up (not evaluated) by the first call
    st, eval_seconds, i = None, 0.0, 0
    while i < todo.size:
        if st is not None and time.perf_counter() + (1.0 + reserve) * eval_seconds > deadline:
            break  # the next start's first evaluation would end past the deadline
        take = 1 if st is None else int(np.clip(_CHUNK_SECONDS / max(eval_seconds, 1e-9), 1, todo.size - i))
        rows = np.zeros(B, bool)
        rows[todo[i:i + take]] = True
        if st is None:
            rows |= ~finite
        new, dt = timed(np.where(rows[:, None], x0, np.nan))
        eval_seconds = dt / take
        st = new if st is None else jax.tree_util.tree_map(
            lambda a, b: jnp.where(jnp.reshape(rows, (B,) + (1,) * (a.ndim - 1)), a, b), new, st)
        started |= rows
        i += take
    return st, eval_seconds, started


def precompile(fun: Callable, batch: int, n: int, *, args: tuple = (), gradient_sampling_programs: bool = True,
               **options) -> None:
    """Compile, in this thread, the BFGS programs of ``minimize(fun, x0 (batch, n), args=args, **options)``.

    A later :func:`minimize` with the same ``fun`` object, batch shape (any
    batch with ``lane_batch=1``, whose programs run one lane per call) and
    options then starts at once; one called from another thread while this
    compiles waits for these programs instead of compiling them again.  With
    ``gs_start="all"`` (every start takes part) the gradient-sampling programs
    are compiled too, last (unless ``gradient_sampling_programs=False``), for
    the whole batch; with "best" for the one lane it samples from.
    ``hifoo`` calls it on a worker thread to compile stage 2 while stage 1 runs.
    """
    cfg, _ = _resolve(n, options)
    prog = _programs(fun, cfg)
    serial = cfg.lane_batch == 1  # then every program runs one lane per call, whatever the batch
    group = 1 if serial else batch
    args = tuple(args)

    def states(lanes):
        X = jax.ShapeDtypeStruct((lanes, n), jnp.float64)
        return X, jax.eval_shape(prog.bfgs_init._jitted, X, X, args)

    X, st = states(group)
    prog.bfgs_init.ensure_compiled(X, X, args)
    prog.bfgs_run.ensure_compiled(st, jax.ShapeDtypeStruct((group,), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32),
                                  args)
    prog.certify.ensure_compiled(st.x, st.g, st.bundle.X, st.bundle.G, st.bundle.mask)
    if gradient_sampling_programs and cfg.gradient_sampling and cfg.gs_maxit > 0:
        gs_group = 1 if serial or cfg.gs_start == "best" else batch

        def gs_args(lanes):
            Xg = jax.ShapeDtypeStruct((lanes, n), jnp.float64)
            return (Xg, jax.ShapeDtypeStruct((lanes,), jnp.float64), Xg, jax.ShapeDtypeStruct((2,), jnp.uint32),
                    jax.ShapeDtypeStruct((lanes,), jnp.bool_), Xg)

        prog.gs_init.ensure_compiled(*gs_args(gs_group))
        gst = jax.eval_shape(prog.gs_init._jitted, *gs_args(gs_group))
        if not serial:
            prog.gs_run.ensure_compiled(gst, jax.ShapeDtypeStruct((gs_group,), jnp.int32), args)
        else:  # the programs of _split_gs_run
            key, P = jax.eval_shape(prog.gs_propose._jitted, gst)
            part = jax.ShapeDtypeStruct((gs_group, _sample_split(cfg), n), jnp.float64)
            prog.gs_propose.ensure_compiled(gst)
            prog.gs_samples.ensure_compiled(gst.x, gst.g, gst.scale, part, args)
            prog.gs_update.ensure_compiled(gst, key, gst.X, gst.G, jax.ShapeDtypeStruct((gs_group,), jnp.int32), args)


def _lane_scales(scale, B: int, n: int) -> np.ndarray:
    """``scale`` (None, ``(n,)`` or ``(B, n)``) as a ``(B, n)`` array of positive finite numbers."""
    if scale is None:
        return np.ones((B, n))
    S = np.asarray(scale, dtype=np.float64)
    if S.shape not in ((n,), (B, n)):
        raise ValueError(f"scale must have shape ({n},) or ({B}, {n}), got {S.shape}")
    if not np.all(np.isfinite(S) & (S > 0)):
        raise ValueError("scale must be positive and finite")
    return np.broadcast_to(S, (B, n)).copy()


def _check_options(o: dict) -> None:
    """Reject option values that would fail deep inside JAX or silently mean something else."""

    def integer(name, lo, allow_none=False):
        v = o[name]
        if allow_none and v is None:
            return
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"option {name} must be an integer >= {lo}, got {v!r}")

    def number(name, lo, strict=False):
        v = o[name]
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"option {name} must be a number, got {v!r}") from None
        if math.isnan(v) or v < lo or (strict and v == lo):
            raise ValueError(f"option {name} must be {'>' if strict else '>='} {lo}, got {o[name]!r}")

    integer("maxit", 1)
    integer("gs_maxit", 0)
    integer("ngrad", 2, allow_none=True)
    integer("lbfgs_memory", 1)
    integer("gs_ladder", 1)
    number("normtol", 0.0)
    number("evaldist", 0.0, strict=True)
    if o["time_limit"] is not None:
        number("time_limit", 0.0, strict=True)
    number("reserve_evaluations", 0.0)
    number("gs_within", 0.0)
    integer("race_after", 0)
    number("race_within", 0.0)
    integer("gs_stall", 0)
    number("gs_stall_rtol", 0.0)
    integer("workers", 1, allow_none=True)
    integer("lane_batch", 1, allow_none=True)
    number("fvalquit", -math.inf)
    for name in ("gradient_sampling", "history", "lower_bounds", "sample_lower_bounds", "gs_unless_fvalquit"):
        if not isinstance(o[name], (bool, np.bool_)):
            raise ValueError(f"option {name} must be True or False, got {o[name]!r}")
    radii = o["gs_radii"]
    if radii is not None:
        try:
            ok = len(radii) > 0 and all(float(r) > 0 and math.isfinite(float(r)) for r in radii)
        except (TypeError, ValueError):
            ok = False
        if isinstance(radii, str) or not ok:
            raise ValueError(f"option gs_radii must be a non-empty sequence of positive radii, got {radii!r}")


def _resolve(n: int, options: dict) -> tuple[Config, float | None]:
    unknown = set(options) - set(_OPTION_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown option(s): {sorted(unknown)}")
    o = {**_OPTION_DEFAULTS, **options}
    _check_options(o)
    ngrad = o["ngrad"] if o["ngrad"] is not None else min(100, 2 * n, n + 10)
    ev = float(o["evaldist"])
    radii = o["gs_radii"] if o["gs_radii"] is not None else (10 * ev, ev, 0.1 * ev)
    radii = tuple(sorted((float(r) for r in radii), reverse=True))
    if o["qp_method"] not in ("jax", "clarabel"):
        raise ValueError("qp_method must be 'jax' or 'clarabel'")
    if o["gs_start"] not in ("all", "best"):
        raise ValueError("gs_start must be 'all' or 'best'")
    cfg = Config(
        normtol=float(o["normtol"]), evaldist=ev, maxit=int(o["maxit"]), ngrad=max(int(ngrad), 2),
        gs_radii=radii, gs_maxit=int(o["gs_maxit"]), gradient_sampling=bool(o["gradient_sampling"]),
        gs_start=o["gs_start"], fvalquit=float(o["fvalquit"]), history=bool(o["history"]),
        lbfgs=n > 100, lbfgs_memory=int(o["lbfgs_memory"]), qp_method=o["qp_method"], gs_ladder=int(o["gs_ladder"]),
        lane_batch=None if o["lane_batch"] is None else int(o["lane_batch"]),
        gs_within=float(o["gs_within"]), lower_bounds=bool(o["lower_bounds"]),
        sample_lower_bounds=bool(o["sample_lower_bounds"]),
        gs_unless_fvalquit=bool(o["gs_unless_fvalquit"]), race_after=int(o["race_after"]),
        race_within=float(o["race_within"]), gs_stall=int(o["gs_stall"]), gs_stall_rtol=float(o["gs_stall_rtol"]),
    )
    return cfg, o["time_limit"]


def _reporter(progress: Callable | None, phase: str, lanes: int):
    """Adapter from batched solver states to ``progress(dict)`` events (or None)."""
    if progress is None:
        return None

    def report(states):
        running = np.asarray(states.status == RUNNING)
        f = np.asarray(states.f)
        f = f[np.isfinite(f)]
        return progress({"phase": phase, "done": int(lanes - running.sum()), "total": int(lanes),
                         "best": float(f.min()) if f.size else math.inf})

    return report


def minimize(fun: Callable, x0, *, args: tuple = (), key=None, scale=None, progress: Callable | None = None,
             **options) -> NonsmoothResult:
    """Minimize a nonsmooth, nonconvex ``fun: R^n -> R U {+inf}`` from a batch of starts.

    BFGS with weak Wolfe line search (HANSO 2.0 defaults) from every start, in
    one jitted ``lax.while_loop`` vmapped over starts; then gradient sampling
    from the BFGS end points that are not yet certified; then the certificate
    ``(dnorm, evaldist)`` at each returned point.  f never increases along a
    run and a point with ``f = +inf`` or NaN is never accepted.

    Parameters
    ----------
    fun : callable
        JAX-traceable ``f(x, *args) -> scalar`` for ``x (n,)`` float64; may return
        +inf or NaN outside its domain.  Gradients (with respect to ``x`` only)
        come from ``jax.value_and_grad``.  Compiled programs are cached per
        (``fun`` object, options) and compiled per shape of ``x0`` and ``args``:
        pass the same function object to reuse them.
    args : tuple of arrays (pytrees), optional
        Data of ``fun``, passed to the compiled programs as arguments (not
        baked in as constants): new data of the same shapes reuse the programs.
    x0 : array ``(B, n)`` or ``(n,)``
        Starting points (a 1-D array is a batch of one).
    scale : array ``(n,)`` or ``(B, n)``, optional
        Positive coordinate scales, per start or shared (default ones).  Start
        ``b`` is optimized in the coordinates ``z = x / scale[b]``: BFGS starts
        from ``H0 = I`` there, gradient sampling samples a box there, and
        ``normtol``, ``evaldist`` and the returned certificate are measured
        there.  ``x`` and ``f`` are returned in the original coordinates.
    key : ``jax.random.PRNGKey``, optional
        Key for gradient sampling (default ``PRNGKey(0)``).  Every start uses the
        same key stream.  With ``lane_batch=1`` a start's result is therefore
        bitwise the same in any batch; with the default ``lane_batch=None`` the
        starts run as one vmapped computation, whose batched kernels may round
        differently from a single start's (1e-16 relative), and a nonsmooth run
        can amplify that into a different path.
    progress : callable, optional
        Called between chunks of ~0.2 s with a dict ``{"phase": "bfgs" | "gs",
        "done": starts finished in this phase, "total": starts in this phase,
        "best": smallest finite f so far (inf if none)}``.  It runs on the host
        and does not change the result, unless it returns ``True``: then the
        run stops as at a time limit (the running starts get ``TIME_LIMIT``).

    Ctrl-C stops the run once the running chunk (~0.2 s, when there is a
    ``progress`` callback or a ``time_limit``; otherwise the whole run) has
    ended, and raises :class:`~hifoojax.nonsmooth.Interrupted` (a
    ``KeyboardInterrupt``) whose ``result`` holds the points reached.

    Options
    -------
    ===================  =============================  ===================================================
    option               default                        meaning
    ===================  =============================  ===================================================
    normtol              1e-6 (HIFOO uses 1e-3)         stop when the certificate ``dnorm <= normtol``
    evaldist             1e-4                           bundle radius (steps longer than this reset it)
    maxit                1000                           BFGS iterations per start
    ngrad                min(100, 2n, n+10)             bundle size / samples per GS iteration
    gs_radii             (10, 1, 0.1) x evaldist        gradient-sampling box sizes (used decreasing)
    gs_maxit             100                            GS iterations per radius
    gs_stall             0 (off, as HANSO)              end a radius once its last ``gs_stall`` iterations
                                                        together lowered f by at most ``gs_stall_rtol |f|``
    gs_stall_rtol        0                              (0: only iterations that lowered f count as progress)
    gradient_sampling    True                           run the GS phase after BFGS
    gs_start             "all"                          GS from every uncertified start, or only "best"
    gs_within            inf                            with "all": only from those with
                                                        ``f <= f_min + gs_within |f_min|`` (``f_min``: the
                                                        best BFGS end point of the batch)
    race_after           0 (no race)                    with ``race_within``: after this many BFGS
                                                        iterations only the starts with ``f <= f_min +
                                                        race_within |f_min|`` go on (``f_min``: the best
                                                        of all starts then); the others stop with status
                                                        ``RACE_LOST`` and take no gradient sampling
    race_within          inf
    fvalquit             -inf                           stop a start as soon as ``f < fvalquit``
    gs_unless_fvalquit   False                          skip gradient sampling when some start reached
                                                        ``f < fvalquit`` (HIFOO's stage 1 samples only
                                                        when no start is stable)
    time_limit           None                           wall-clock seconds (compilation included)
    reserve_evaluations  0                              with time_limit: stop early enough to leave the time
                                                        of this many evaluations (measured) for the caller
    history              False                          record f after every BFGS iteration
    lbfgs_memory         10                             L-BFGS pairs (used when n > 100)
    qp_method            "jax"                          final certificate QP: "jax" or "clarabel"
    gs_ladder            32                             max pull-back rungs for non-finite samples
    lane_batch           None                           None: vmap all starts; 1: one start per program
                                                        call (see ``config.map_lanes``), so one compiled
                                                        program serves every batch size
    workers              None (the usable cores)        with ``lane_batch=1``: threads that take the starts
                                                        one at a time (see ``lane_groups``); the iterates
                                                        do not depend on it
    lower_bounds         False                          ``fun(x, *args, bound=b)`` may stop early: when
                                                        ``f(x) >= b`` it may return any value in
                                                        ``[b, f(x)]``.  Line-search trials pass the level
                                                        they must beat (``linesearch``), every other call
                                                        ``b = inf``; the iterates are those of exact values
    sample_lower_bounds  False                          gradient-sampling points call ``fun(x, *args,
                                                        bound=-1e300)``: any lower bound of ``f`` there, with
                                                        its gradient, may come back (only the samples'
                                                        gradients are used)
    ===================  =============================  ===================================================

    Returns
    -------
    NonsmoothResult
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim == 1:
        x0 = x0[None]
    if x0.ndim != 2:
        raise ValueError("x0 must have shape (B, n) or (n,)")
    B, n = x0.shape
    if B == 0:
        raise ValueError("x0 has no starts (shape (0, n)): pass at least one starting point")
    if not isinstance(args, (tuple, list)):
        raise TypeError(f"args must be a tuple of fun's extra arguments, got {type(args).__name__} "
                        "(for one array a, pass args=(a,))")
    S = _lane_scales(scale, B, n)
    x0 = x0 / S  # each lane's own coordinates from here on; back to x at the end
    cfg, time_limit = _resolve(n, options)
    cfg_reserve = float(options.get("reserve_evaluations", 0.0))
    workers = group_count(options.get("workers"), B, cfg.lane_batch == 1)
    cores = usable_cores() if options.get("workers") is None else int(options["workers"])  # (threads allowed)
    key = jax.random.PRNGKey(0) if key is None else key
    deadline = None if time_limit is None else time.perf_counter() + float(time_limit)
    _memory_maps.relieve_pressure()
    prog = _programs(fun, cfg)
    args = jax.tree_util.tree_map(jnp.asarray, tuple(args))
    compile_before = blocked_seconds()

    # Under a time limit no program is compiled (or awaited) past the deadline: a compilation that
    # would end later goes on in a worker thread and this run stops as at the deadline.
    with compile_deadline(deadline):
        # lanes one after the other: one lane per program call, on a pool of `workers` threads
        groups = LaneGroups(B, workers) if cfg.lane_batch == 1 else None
        return _minimize(prog, args, x0, S, cfg, cfg_reserve, key, deadline, progress, B, n, compile_before,
                         groups, cores)


def _not_started(x, cfg: Config, compile_time: float) -> NonsmoothResult:
    """Every start TIME_LIMIT, none evaluated: the first program was not compiled in time."""
    B = x.shape[0]
    nan = np.full(B, np.nan)
    zeros = np.zeros(B, np.int64)
    hist = np.full((B, cfg.maxit), np.nan) if cfg.history else None
    return NonsmoothResult(x=x, f=nan.copy(), status=np.full(B, Status.TIME_LIMIT, np.int32), dnorm=nan.copy(),
                           evaldist=nan.copy(), iterations=zeros, evaluations=zeros.copy(), best=0, history=hist,
                           history_evaluations=None if hist is None else hist.copy(), compile_time=compile_time)


_PER_LANE = ("x", "f", "status", "dnorm", "evaldist", "iterations", "evaluations", "history", "history_evaluations")


def select_lanes(r: NonsmoothResult, lanes: slice) -> NonsmoothResult:
    """The result ``r`` restricted to the ``lanes`` slice of its starts (``best`` recomputed)."""
    cut = {name: (None if getattr(r, name) is None else getattr(r, name)[lanes]) for name in _PER_LANE}
    return r._replace(best=int(np.argmin(np.where(np.isfinite(cut["f"]), cut["f"], np.inf))), **cut)


class _StatusAndValues(NamedTuple):
    """What a progress report reads of the solver states (see :func:`_reporter`)."""

    status: np.ndarray
    f: np.ndarray


def _drive_grouped(groups: LaneGroups | None, run, states, running, total, deadline, report, **kw):
    """:func:`_drive`, or with ``groups`` one :func:`_drive` per lane, on the groups' threads.

    ``report`` then sees the ``status`` and ``f`` of all lanes (the latest of
    each lane, merged on the host: the only fields :func:`_reporter` reads)
    after every chunk of any lane, and when it returns True every lane stops
    as at the deadline (lanes not begun keep their states).  Ctrl-C stops every
    lane and raises :class:`_StoppedStates` with the merged states.
    """
    if groups is None:
        return _drive(run, states, running, total, deadline, report, **kw)
    subs = groups.split(states)
    latest = [(np.asarray(s.status), np.asarray(s.f)) for s in subs]
    lock = threading.Lock()
    stop = threading.Event()

    interrupted = threading.Event()  # a KeyboardInterrupt in a group's thread (raised by the report)

    def drive(i, stop):
        def group_report(s):
            with lock:  # (once a group has stopped the run, the report is not called again)
                latest[i] = (np.asarray(s.status), np.asarray(s.f))
                if report is not None and not stop.is_set():
                    merged = _StatusAndValues(groups.merge_host([a for a, _ in latest]),
                                              groups.merge_host([b for _, b in latest]))
                    try:
                        if report(merged) is True:
                            stop.set()
                    except BaseException:
                        stop.set()
                        raise
            return True if stop.is_set() else None

        try:
            return _drive(run, subs[i], running, total, deadline, group_report, **kw)
        except _StoppedStates as e:  # the other groups stop after their chunk
            interrupted.set()
            stop.set()
            return e.states, True

    try:
        out = groups.run(drive, list(range(groups.lanes)), deadline, stop, skipped=lambda i: (subs[i], True))
    except GroupsInterrupted as e:  # Ctrl-C: every group ended its chunk, and these are its states
        out, interrupted_here = e.results, True
    else:
        interrupted_here = interrupted.is_set()
    merged = groups.merge([o[0] for o in out])
    if interrupted_here:
        raise _StoppedStates(merged)
    return merged, any(o[1] for o in out)


def _init_grouped(groups: LaneGroups | None, init, x0, S, deadline, reserve, serial):
    """:func:`_init_lanes` of ``init(Z, S)`` (starts ``Z``, their scales ``S``), or with ``groups`` one call per
    lane on the groups' threads (merged; the evaluation time is the largest of the lanes').

    With a deadline, a lane is not evaluated when its first evaluation (the
    longest measured so far, plus ``reserve`` of them) would end past it: it
    gets the state of a non-finite start and ``started`` False.
    """
    if groups is None:
        S_all = jnp.asarray(S)
        return _init_lanes(lambda Z: init(Z, S_all), x0, deadline, reserve, serial)
    measured: list = []  # seconds of one evaluation, per lane evaluated so far

    def one(i, stop):
        Z, finite = x0[i:i + 1], bool(np.all(np.isfinite(x0[i])))
        late = bool(deadline is not None and finite and len(measured) > 0
                    and time.perf_counter() + (1.0 + reserve) * max(measured) > deadline)
        st, dt, _ = _init_lanes(lambda Z: init(Z, jnp.asarray(S[i:i + 1])), np.full_like(Z, np.nan) if late else Z,
                                None, reserve, serial)
        if finite and not late:
            measured.append(dt)
        return st, dt if finite else 0.0, np.array([not late])

    out = groups.run(one, list(range(groups.lanes)), deadline)
    return groups.merge([o[0] for o in out]), max(o[1] for o in out), np.concatenate([o[2] for o in out])


def _certify(prog, groups: LaneGroups | None, *arrays):
    """``prog.certify(*arrays)`` (leading lane axis), with ``groups`` one lane per call (one program)."""
    if groups is None:
        return prog.certify(*arrays)
    host = [np.asarray(a) for a in arrays]
    outs = [prog.certify(*(h[i:i + 1] for h in host)) for i in range(host[0].shape[0])]
    return tuple(np.concatenate([np.asarray(o[k]) for o in outs]) for k in range(len(outs[0])))


def _race(states, within: float):
    """``states`` with the running lanes whose ``f`` exceeds ``f_min + within |f_min|`` (``f_min``: the least
    finite ``f`` of all lanes, running or not) set to ``RACE_LOST``."""
    f = np.asarray(states.f)
    status = np.asarray(states.status).copy()
    fb = np.where(np.isfinite(f), f, np.inf)
    f_min = fb.min()
    if math.isfinite(f_min):
        status[(status == RUNNING) & (fb > f_min + within * abs(f_min))] = Status.RACE_LOST
    return states._replace(status=status if isinstance(states.status, np.ndarray) else jnp.asarray(status))


def _minimize(prog, args, x0, S, cfg, cfg_reserve, key, deadline, progress, B, n, compile_before,
              groups: LaneGroups | None = None, cores: int = 1):
    # --- BFGS phase -------------------------------------------------------------
    S_dev = jnp.asarray(S)
    try:
        st, eval_seconds, started = _init_grouped(groups, lambda Z, Sg: prog.bfgs_init(Z, Sg, args), x0, S, deadline,
                                                  cfg_reserve, cfg.lane_batch == 1)
    except CompileTimeout:
        return _not_started(x0 * S, cfg, blocked_seconds() - compile_before)
    except KeyboardInterrupt:  # (in a thread of lane groups too) not every start has been evaluated
        raise Interrupted(None) from None
    if deadline is not None:  # leave time for what the caller does after (reserve_evaluations)
        deadline -= cfg_reserve * eval_seconds
    interrupted = False  # Ctrl-C: the points reached are returned in Interrupted (no gradient sampling)
    def drive_bfgs(states, run, running):
        return _drive_grouped(groups, run, states, running, cfg.maxit, deadline, _reporter(progress, "bfgs", B),
                              eval_seconds=eval_seconds, serial=cfg.lane_batch == 1, resumable=True)

    def run_bfgs(s, b, m):
        return prog.bfgs_run(s, b, m, args)

    try:
        K = cfg.race_after
        if 0 < K < cfg.maxit and B > 1 and math.isfinite(cfg.race_within):
            # Every start to iteration K (a step makes at most one iteration, so a budget of K - k steps
            # cannot pass it), then only those within race_within of the best go on: their iterates are
            # those of a run without the race.
            def up_to_K(s, b, m):
                left = np.maximum(K - np.asarray(s.k), 0)
                return run_bfgs(s, jnp.asarray(np.minimum(np.asarray(b), left), jnp.int32), m)

            st, timed_out = drive_bfgs(st, up_to_K, lambda s: (s.status == RUNNING) & (s.k < K))
            if not timed_out:
                st, timed_out = drive_bfgs(_race(st, cfg.race_within), run_bfgs, lambda s: s.status == RUNNING)
        else:
            st, timed_out = drive_bfgs(st, run_bfgs, lambda s: s.status == RUNNING)
    except CompileTimeout:  # the states are those after the first evaluation
        timed_out = True
    except _StoppedStates as e:
        st, timed_out, interrupted = e.states, True, True
    stopped_code = Status.INTERRUPTED if interrupted else Status.TIME_LIMIT
    status = np.asarray(st.status).copy()
    x, f, g = (np.asarray(a).copy() for a in (st.x, st.f, st.g))
    if not started.all():  # the time ran out before these starts were evaluated once
        timed_out = True
        status[~started], x[~started], f[~started] = Status.TIME_LIMIT, x0[~started], np.nan
    if timed_out:
        stopped = status == RUNNING
        status[stopped] = stopped_code
        # a suspended line search has already found a strictly better point (or none: alpha = 0)
        better = stopped & np.asarray(st.pending) & (np.asarray(st.search.alpha) > 0)
        x[better], f[better], g[better] = (np.asarray(a)[better] for a in (st.search.x, st.search.f, st.search.g))
    iterations = np.asarray(st.k).copy()
    evaluations = np.asarray(st.nevals).copy()
    evaluations[~started] = 0
    try:
        dn, ed, _ = _certify(prog, groups, x, g, st.bundle.X, st.bundle.G, st.bundle.mask)
    except CompileTimeout:  # past the deadline: no certificate (the starts end TIME_LIMIT anyway)
        dn = ed = np.full(B, np.nan)
        timed_out = True
        status[status == RUNNING] = Status.TIME_LIMIT
    dnorm, evald = np.asarray(dn).copy(), np.asarray(ed).copy()
    Xb, Gb, mb = (np.array(a) for a in (st.bundle.X, st.bundle.G, st.bundle.mask))
    local = np.ones(B, bool)  # whether the certificate's points are near the returned point (see below)

    # --- gradient sampling phase ---------------------------------------------------
    needs = np.isin(status, [Status.MAX_ITERATIONS, Status.LINESEARCH_FAILED, Status.NOT_DESCENT])
    needs &= dnorm > cfg.normtol
    if cfg.gs_unless_fvalquit and np.any(status == Status.FVALQUIT):
        needs[:] = False  # a start reached the target: the caller needs no other
    if needs.any():
        fb = np.where(np.isfinite(f), f, np.inf)
        f_min = fb.min()
        if cfg.gs_start == "best":
            only = np.zeros(B, bool)
            only[int(np.argmin(fb))] = True
            needs &= only
        elif math.isfinite(cfg.gs_within) and math.isfinite(f_min):
            needs &= fb <= f_min + cfg.gs_within * abs(f_min)
    gs_compiled = True
    if cfg.gradient_sampling and needs.any() and not timed_out and cfg.gs_maxit > 0:
        if groups is None:  # vmapped lanes: every lane, those that sample first
            lanes = np.flatnonzero(needs) if cfg.gs_start == "best" else np.argsort(~needs, kind="stable")
        else:  # one lane per call: only those that sample
            lanes = np.flatnonzero(needs)
        try:
            gs_groups = None if groups is None else LaneGroups(len(lanes), groups.workers)
            if gs_groups is None:
                gst = prog.gs_init(jnp.asarray(x[lanes]), jnp.asarray(f[lanes]), jnp.asarray(g[lanes]), key,
                                   jnp.asarray(needs[lanes]), S_dev[lanes])
            else:
                gst = gs_groups.merge([prog.gs_init(x[[i]], f[[i]], g[[i]], key, needs[[i]], S[[i]]) for i in lanes])
            total = cfg.gs_maxit * len(cfg.gs_radii)
            sampling = needs[lanes] if gs_groups is None else 1
            if gs_groups is None:
                run_gs, close = (lambda s, b: prog.gs_run(s, b, args)), (lambda: None)
            else:
                run_gs, close = _split_gs_run(prog, args, cfg, cores - gs_groups.workers)
            try:
                gst, gs_timed_out = _drive_grouped(gs_groups, run_gs, gst, lambda s: s.status == RUNNING, total,
                                                   deadline, _reporter(progress, "gs", len(lanes)),
                                                   step_seconds=eval_seconds * cfg.ngrad * int(np.sum(sampling)))
            finally:
                close()
        except _StoppedStates as e:
            gst, gs_timed_out, interrupted = e.states, True, True
        except CompileTimeout:  # no gradient sampling: the BFGS end points stand, stopped by the clock
            gs_compiled = False
            status[needs] = Status.TIME_LIMIT
    if cfg.gradient_sampling and needs.any() and not timed_out and cfg.gs_maxit > 0 and gs_compiled:
        gstat = np.asarray(gst.status)
        try:
            c1 = _certify(prog, groups, gst.x, gst.g, Xb[lanes], Gb[lanes], mb[lanes])
            c2 = _certify(prog, groups, gst.x, gst.g, gst.X, gst.G, np.ones(gst.G.shape[:2], bool))
            d1, e1, d2, e2 = (np.asarray(a) for a in (c1[0], c1[1], c2[0], c2[1]))
        except CompileTimeout:  # the GS points stand, without a certificate
            d1 = e1 = d2 = e2 = np.full(len(lanes), np.nan)
            gs_timed_out = True
        # A certificate counts only if its points lie in the largest sampling box around the returned point
        # (half-diagonal sqrt(n) / 2 of its side): the smallest-dnorm sample set kept by gradient sampling can
        # be from an iteration long before, far from where the lane ended (Chebyshev-Rosenbrock, n = 4:
        # dnorm 1e-12 at evaldist 0.29, against radii of at most 1e-3).
        reach = 0.5 * math.sqrt(n) * max(cfg.gs_radii) * (1 + 1e-9)
        ok1, ok2 = e1 <= reach, e2 <= reach
        use_gs = np.where(ok1 == ok2, d2 < d1, ok2)
        ran = needs[lanes]
        sel = lanes[ran]
        x[sel], f[sel], g[sel] = (np.asarray(a)[ran] for a in (gst.x, gst.f, gst.g))
        dnorm[sel] = np.where(use_gs, d2, d1)[ran]
        evald[sel] = np.where(use_gs, e2, e1)[ran]
        local[sel] = np.where(use_gs, ok2, ok1)[ran]
        # keep the chosen bundle (for the optional Clarabel re-check)
        pick = ran & use_gs
        Xb[lanes[pick]], Gb[lanes[pick]] = np.asarray(gst.X)[pick], np.asarray(gst.G)[pick]
        mb[lanes[pick]] = True
        iterations[lanes] += np.asarray(gst.iters)
        evaluations[lanes] += np.asarray(gst.nevals)
        for code in (Status.FVALQUIT, Status.UNBOUNDED):
            status[lanes[ran & (gstat == code)]] = code
        if gs_timed_out:
            status[lanes[ran & (gstat == RUNNING)]] = Status.INTERRUPTED if interrupted else Status.TIME_LIMIT

    # --- final certificate ---------------------------------------------------------
    if cfg.qp_method == "clarabel":
        for i in range(B):
            if not np.isfinite(f[i]):
                continue
            Ga = np.concatenate([g[i][None], Gb[i]]).T
            ma = np.concatenate([[True], mb[i]])
            dc = float(np.linalg.norm(min_norm_in_hull(Ga, ma, method="clarabel").d))
            dnorm[i] = min(dnorm[i], dc)
    certifiable = ~np.isin(status, [Status.NONFINITE_START, Status.FVALQUIT, Status.UNBOUNDED, Status.TIME_LIMIT,
                                    Status.INTERRUPTED])
    status[certifiable & local & (dnorm <= cfg.normtol)] = Status.CONVERGED
    # a start that could not be evaluated at x0 has no certificate (not a perfect one)
    nonfinite = status == Status.NONFINITE_START
    dnorm[nonfinite], evald[nonfinite] = np.nan, np.nan
    fb = np.where(np.isfinite(f), f, np.inf)
    result = NonsmoothResult(
        x=x * S, f=f, status=status.astype(np.int32), dnorm=dnorm, evaldist=evald,
        iterations=iterations, evaluations=evaluations, best=int(np.argmin(fb)),
        history=np.asarray(st.hist[..., 0]) if cfg.history else None,
        history_evaluations=np.asarray(st.hist[..., 1]) if cfg.history else None,
        compile_time=blocked_seconds() - compile_before,
    )
    if interrupted:
        raise Interrupted(result)
    return result
