"""BFGS for nonsmooth functions (HANSO style) as an init/step/terminate state machine.

One lane = one start; :func:`bfgs_run` vmaps a ``lax.while_loop`` over lanes.
Inverse-Hessian BFGS with weak Wolfe line search (c1 = 0, c2 = 0.5); the update
is skipped when ``s^T y <= 0``; ``H0 = I`` is scaled by ``s^T y / y^T y`` at the
first iteration.  With ``cfg.lbfgs`` (n > 100) an L-BFGS memory of the last
``lbfgs_memory`` pairs (only pairs with ``s^T y > 0``) replaces H, and ``H0`` is
rescaled at every stored pair.  The certificate bundle follows
:func:`hifoojax.nonsmooth.bundle.bundle_update`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .bundle import Bundle, bundle_new, bundle_update
from .config import Config, in_lane_coordinates, run_lanes
from .linesearch import SearchState, search_start, weak_wolfe
from .qp import min_norm_in_hull
from .status import RUNNING, Status


class LBFGSMemory(NamedTuple):
    """``S, Y (m, n)`` pairs, ``rho (m,) = 1 / s^T y``, ``mask (m,)``, ``ptr``
    (newest slot), ``gamma`` (scale of ``H0 = gamma I``)."""

    S: jax.Array
    Y: jax.Array
    rho: jax.Array
    mask: jax.Array
    ptr: jax.Array
    gamma: jax.Array


class BFGSState(NamedTuple):
    """State of one start.  ``H`` is ``(n, n)`` or an :class:`LBFGSMemory`;
    ``hist (maxit, 2)``: f and the cumulative evaluation count after each
    iteration (NaN padded; shape ``(0, 2)`` if history is off).  ``search`` is
    the line search of the current iteration while ``pending`` (it was
    suspended after ``max_evals`` trials and resumes at the next step).
    ``dnorm`` is the bundle's certificate, or a lower bound of it above
    ``normtol`` (see :func:`_certificate_norm`); ``direction`` the unit
    vector that last bounded it.
    ``x``, ``g``, ``H`` and the bundle are in the lane's coordinates
    ``z = x_f / scale`` (``scale (n,)``, see :func:`~.config.in_lane_coordinates`)."""

    x: jax.Array
    f: jax.Array
    g: jax.Array
    H: jax.Array | LBFGSMemory
    bundle: Bundle
    k: jax.Array
    nevals: jax.Array
    status: jax.Array
    dnorm: jax.Array
    hist: jax.Array
    search: SearchState
    pending: jax.Array
    scale: jax.Array
    direction: jax.Array


def _direction(H, g: jax.Array) -> jax.Array:
    """``-H g`` for a dense ``H``, or the L-BFGS two-loop recursion."""
    if not isinstance(H, LBFGSMemory):
        return -(H @ g)
    m = H.mask.shape[0]
    order = (H.ptr - jnp.arange(m)) % m  # newest first

    def first(q, i):
        a = jnp.where(H.mask[i], H.rho[i] * (H.S[i] @ q), 0.0)
        return q - a * H.Y[i], a

    q, a = jax.lax.scan(first, g, order)

    def second(r, ia):
        i, ai = ia
        b = H.rho[i] * (H.Y[i] @ r)
        return jnp.where(H.mask[i], r + H.S[i] * (ai - b), r), None

    r, _ = jax.lax.scan(second, H.gamma * q, (order[::-1], a[::-1]))
    return -r


def _update(H, s: jax.Array, y: jax.Array, first: jax.Array):
    """BFGS update of the inverse Hessian, skipped when ``s^T y <= 0``."""
    sty = s @ y
    yy = y @ y
    ok = (sty > 0) & jnp.isfinite(sty) & (yy > 0)
    safe = jnp.where(ok, sty, 1.0)
    if isinstance(H, LBFGSMemory):
        p = (H.ptr + 1) % H.mask.shape[0]
        new = LBFGSMemory(H.S.at[p].set(s), H.Y.at[p].set(y), H.rho.at[p].set(1.0 / safe),
                          H.mask.at[p].set(True), p, safe / jnp.where(ok, yy, 1.0))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, H)
    H1 = jnp.where(first, H * (safe / jnp.where(ok, yy, 1.0)), H)
    rho = 1.0 / safe
    Hy = H1 @ y
    Hn = H1 - rho * (jnp.outer(s, Hy) + jnp.outer(Hy, s)) + (rho * rho * (y @ Hy) + rho) * jnp.outer(s, s)
    return jnp.where(ok, Hn, H)


def _certificate_norm(bundle: Bundle, g: jax.Array, direction: jax.Array, normtol: float):
    """``(dnorm, direction)``: the norm of the min-norm element of the convex hull of the bundle's
    gradients, or a lower bound of it when that already exceeds ``normtol``.

    For a unit vector ``u`` every point ``d`` of the hull has ``||d|| >= u^T d >= min_j u^T g_j``.  With
    ``u`` the previous min-norm direction (``direction``; its bound is tight for the previous bundle,
    which differs by one gradient) or the newest gradient ``g``'s, the Wolfe QP (tens of operations
    per iteration of it, most of a BFGS iteration's own cost on a small problem) runs only when
    neither bound exceeds ``normtol``.  The stopping test ``dnorm <= normtol`` decides the same
    either way, so the iterates are those of the QP at every iteration.
    """
    unit = lambda v: v / jnp.where(jnp.linalg.norm(v) > 0, jnp.linalg.norm(v), 1.0)  # noqa: E731
    U = jnp.stack([direction, unit(g)])
    bounds = jnp.min(jnp.where(bundle.mask[None, :], U @ bundle.G.T, jnp.inf), axis=1)
    i = jnp.argmax(bounds)
    skip = bounds[i] > normtol

    def exact(_):
        r = min_norm_in_hull(bundle.G.T, bundle.mask)
        return jnp.sqrt(r.q), unit(r.d)

    return jax.lax.cond(skip, lambda _: (bounds[i], U[i]), exact, None)


def bfgs_init(value_and_grad: Callable, x0: jax.Array, cfg: Config, scale: jax.Array | None = None) -> BFGSState:
    """Evaluate f at ``x0 (n,)`` and build the initial state (status may be final).

    ``x0`` is in the lane's coordinates ``z = x / scale`` (``scale (n,)``,
    positive, default ones), and so is everything in the state.
    """
    n = x0.shape[0]
    scale = jnp.ones_like(x0) if scale is None else jnp.asarray(scale, x0.dtype)
    value_and_grad = in_lane_coordinates(value_and_grad, scale)
    # A start with a non-finite entry (NaN padding, a lane not started yet) is not evaluated at all
    # when the lanes run one after the other (under vmap the cond is a select and both sides run).
    out = jax.eval_shape(value_and_grad, x0)
    skip = lambda x: jax.tree_util.tree_map(lambda o: jnp.full(o.shape, jnp.nan, o.dtype), out)  # noqa: E731
    f, g = jax.lax.cond(jnp.all(jnp.isfinite(x0)), value_and_grad, skip, x0)
    finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(g))
    g = jnp.where(finite, g, 0.0)
    gnorm = jnp.linalg.norm(g)
    status = jnp.where(~finite, Status.NONFINITE_START,
                       jnp.where(f < cfg.fvalquit, Status.FVALQUIT,
                                 jnp.where(gnorm <= cfg.normtol, Status.CONVERGED, RUNNING))).astype(jnp.int32)
    if cfg.lbfgs:
        m = cfg.lbfgs_memory
        H = LBFGSMemory(jnp.zeros((m, n)), jnp.zeros((m, n)), jnp.zeros((m,)), jnp.zeros((m,), bool),
                        jnp.int32(m - 1), jnp.asarray(1.0))
    else:
        H = jnp.eye(n, dtype=x0.dtype)
    hist = jnp.full((cfg.maxit if cfg.history else 0, 2), jnp.nan, x0.dtype)  # (a strong dtype: see _compiled.Program)
    return BFGSState(x0, f, g, H, bundle_new(x0, g, cfg.ngrad), jnp.int32(0), jnp.int32(1), status,
                     jnp.where(finite, gnorm, jnp.inf), hist, search_start(x0, f, g, False), jnp.bool_(False),
                     scale, g / jnp.where(gnorm > 0, gnorm, 1.0))


def bfgs_step(value_and_grad: Callable, s: BFGSState, cfg: Config, max_evals=None) -> BFGSState:
    """One BFGS iteration: direction, weak Wolfe search, bundle, certificate, update.

    With ``max_evals`` the line search stops after that many trials and the
    state is returned ``pending`` (nothing else changes); the next step resumes
    that search, so the sequence of iterates does not depend on ``max_evals``.
    """
    value_and_grad = in_lane_coordinates(value_and_grad, s.scale)
    p = _direction(s.H, s.g)  # unchanged while a search is pending: H and g are unchanged
    descent = s.g @ p < 0
    fresh = search_start(s.x, s.f, s.g, descent)
    start = jax.tree_util.tree_map(lambda a, b: jnp.where(s.pending, a, b), s.search, fresh)
    ls, search = weak_wolfe(value_and_grad, s.x, s.f, s.g, p, c1=0.0, c2=0.5, fvalquit=cfg.fvalquit,
                            resume=start, max_evals=max_evals, bounded=cfg.lower_bounds)
    nevals = s.nevals + (search.nevals - start.nevals)
    suspended = s._replace(nevals=nevals, search=search, pending=jnp.bool_(True))
    bundle = bundle_update(s.bundle, ls.x, ls.g, ls.t * jnp.linalg.norm(p), cfg.evaldist)
    dnorm, direction = _certificate_norm(bundle, ls.g, s.direction, cfg.normtol)
    H = _update(s.H, ls.x - s.x, ls.g - s.g, s.k == 0)
    k = s.k + 1
    status = jnp.select(
        [~descent, ls.quit, ls.fail == 1, ls.fail == -1, dnorm <= cfg.normtol, k >= cfg.maxit],
        [Status.NOT_DESCENT, Status.FVALQUIT, Status.LINESEARCH_FAILED, Status.UNBOUNDED,
         Status.CONVERGED, Status.MAX_ITERATIONS],
        RUNNING,
    ).astype(jnp.int32)
    hist = s.hist.at[s.k].set(jnp.stack([ls.f, nevals.astype(ls.f.dtype)])) if cfg.history else s.hist
    new = BFGSState(ls.x, ls.f, ls.g, H, bundle, k, nevals, status, dnorm, hist, search, jnp.bool_(False),
                    s.scale, direction)
    # A non-descent lane keeps its point and bundle; only the status changes.
    keep = s._replace(status=status, k=k)
    done = jax.tree_util.tree_map(lambda a, b: jnp.where(descent, a, b), new, keep)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(search.done, a, b), done, suspended)


def bfgs_running(s: BFGSState) -> jax.Array:
    """Terminate predicate (negated): True while the lane still iterates."""
    return s.status == RUNNING


def bfgs_run(value_and_grad: Callable, states: BFGSState, budget: jax.Array, cfg: Config,
             max_evals: jax.Array | None = None) -> BFGSState:
    """At most ``budget`` steps on every lane of the batched ``states``, each making at most
    ``max_evals`` line-search trials (a step that runs out leaves the lane ``pending``)."""

    return run_lanes(lambda s: bfgs_step(value_and_grad, s, cfg, max_evals), bfgs_running, states, budget,
                     cfg.lane_batch)
