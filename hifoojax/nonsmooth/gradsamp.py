"""Gradient sampling (Burke, Lewis & Overton) as an init/step/terminate state machine.

Per iteration at radius ``r``: ``ngrad - 1`` points uniform in the box
``x + r (U - 1/2)`` (as HANSO), all evaluated in one ``vmap(value_and_grad)``
call; samples with non-finite value or gradient are pulled back towards ``x``
along ``x + 2^-j (x_s - x)``, one rung at a time for all samples at once,
keeping the first finite rung (after
``cfg.gs_ladder`` rungs a sample is replaced by ``x`` itself).  The direction
is minus the min-norm element of the convex hull of ``{g(x)} U {g(x_s)}``,
followed by a weak Wolfe search with ``c1 = c2 = 0``.  A radius ends when
``||d|| <= normtol``, when ``-d`` is not a descent direction, after
``gs_maxit`` iterations, or (``gs_stall > 0``) when the last ``gs_stall``
iterations together lowered f by at most ``gs_stall_rtol |f|``; radii are
used in decreasing order, each continuing from the previous end point.
f never increases.  The sample set with the smallest ``||d||`` is kept for
the certificate.

Every lane uses the same ``key`` stream (samples are offsets from each lane's
own ``x``), so a lane's result does not depend on the batch it runs in.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .config import Config, in_lane_coordinates, run_lanes
from .linesearch import weak_wolfe
from .qp import min_norm_in_hull
from .status import RUNNING, Status

#: Internal status of a lane whose radii are exhausted (or that never ran).
DONE = -2


class GSState(NamedTuple):
    """One lane: current ``x (n,), f, g (n,)``; PRNG ``key``; radius index ``ri``
    and iteration ``it`` within it; total ``iters``; ``nevals``; ``status``;
    best sample set ``X, G (ngrad, n)`` with its ``dnorm``; ``fref``, the value at
    the last iteration that made progress (``cfg.gs_stall``), and ``stall``, the
    iterations since; all in the lane's coordinates ``z = x_f / scale``
    (``scale (n,)``, see :func:`~.config.in_lane_coordinates`)."""

    x: jax.Array
    f: jax.Array
    g: jax.Array
    key: jax.Array
    ri: jax.Array
    it: jax.Array
    iters: jax.Array
    nevals: jax.Array
    status: jax.Array
    X: jax.Array
    G: jax.Array
    dnorm: jax.Array
    scale: jax.Array
    fref: jax.Array
    stall: jax.Array


def gs_init(x: jax.Array, f: jax.Array, g: jax.Array, key: jax.Array, active: jax.Array, cfg: Config,
            scale: jax.Array | None = None) -> GSState:
    """State at a BFGS end point (``x``, ``g`` in the lane's coordinates, ``scale`` default ones);
    ``active=False`` (or non-finite f) makes the lane a no-op."""
    scale = jnp.ones_like(x) if scale is None else jnp.asarray(scale, x.dtype)
    N = cfg.ngrad
    run = jnp.asarray(active, bool) & jnp.isfinite(f)
    return GSState(x, f, g, key, jnp.int32(0), jnp.int32(0), jnp.int32(0), jnp.int32(0),
                   jnp.where(run, RUNNING, DONE).astype(jnp.int32),
                   jnp.broadcast_to(x, (N,) + x.shape), jnp.broadcast_to(g, (N,) + g.shape), jnp.asarray(jnp.inf, x.dtype),
                   scale, jnp.asarray(f), jnp.int32(0))


def _finite(f: jax.Array, g: jax.Array) -> jax.Array:
    return jnp.isfinite(f) & jnp.all(jnp.isfinite(g), axis=-1)


#: With ``sample_lower_bounds`` the sample points are evaluated with ``bound = -SAMPLE_BOUND`` (finite, so
#: that a function may scale it): any value ``<= f(x)`` may come back, with its gradient.
SAMPLE_BOUND = 1e300


def sample_points(x: jax.Array, key: jax.Array, r, cfg: Config) -> jax.Array:
    """The ``ngrad - 1`` sample points ``x + r (U - 1/2)``, ``U`` uniform in ``[0, 1]^n``: ``(ngrad - 1, n)``."""
    U = jax.random.uniform(key, (cfg.ngrad - 1, x.shape[0]), dtype=x.dtype)
    return x + r * (U - 0.5)


def evaluate_samples(value_and_grad: Callable, x: jax.Array, g: jax.Array, Xs0: jax.Array, cfg: Config):
    """``(Xs, gs, nevals)`` of the sample points ``Xs0 (k, n)`` around ``x``: each row is the first finite
    rung ``x + 2^-j (Xs0_i - x)``, ``j = 0, ..., gs_ladder`` (``x`` and ``g`` after the last rung).

    Every rung evaluates all ``k`` points in one vmapped call (rung 0 is the
    points themselves); the loop stops once all are finite.  With
    ``sample_lower_bounds`` each point is evaluated with
    ``bound = -SAMPLE_BOUND``: its value may be any lower bound (it is not used;
    only finiteness and the gradient are).  A row depends on
    its own point only, so any split of the sample points gives the same rows.
    A single evaluation site keeps the compiled program small (one vmapped
    copy of ``f`` instead of two).
    """
    k = Xs0.shape[0]
    if cfg.sample_lower_bounds:  # (only the samples' gradients are used)
        vg = jax.vmap(lambda z: value_and_grad(z, jnp.asarray(-SAMPLE_BOUND, z.dtype)))
    else:
        vg = jax.vmap(value_and_grad)

    def cond(c):
        _, _, ok, j, _ = c
        return (j == 0) | (jnp.any(~ok) & (j <= cfg.gs_ladder))

    def body(c):
        Xs, gs, ok, j, nev = c
        P = x + jnp.exp2(-j.astype(x.dtype)) * (Xs0 - x)
        fP, gP = vg(P)
        found = ~ok & _finite(fP, gP)
        Xs = jnp.where(found[:, None], P, Xs)
        gs = jnp.where(found[:, None], gP, gs)
        return Xs, gs, ok | found, j + 1, nev + k

    init = (Xs0, jnp.zeros_like(Xs0), jnp.zeros((k,), bool), jnp.int32(0), jnp.int32(0))
    Xs, gs, ok, _, nev = jax.lax.while_loop(cond, body, init)
    Xs = jnp.where(ok[:, None], Xs, x)
    gs = jnp.where(ok[:, None], gs, g)
    return Xs, gs, nev


def sample_bundle(value_and_grad: Callable, x: jax.Array, g: jax.Array, key: jax.Array, r, cfg: Config):
    """``(X, G, nevals)``: ``X, G (ngrad, n)`` with ``(x, g)`` first, then the samples of
    :func:`sample_points` as :func:`evaluate_samples` returns them."""
    Xs, gs, nev = evaluate_samples(value_and_grad, x, g, sample_points(x, key, r, cfg), cfg)
    return jnp.concatenate([x[None], Xs]), jnp.concatenate([g[None], gs]), nev


def _radius(s: GSState, cfg: Config) -> jax.Array:
    radii = jnp.asarray(cfg.gs_radii, s.x.dtype)
    return radii[jnp.minimum(s.ri, radii.shape[0] - 1)]


def gs_propose(s: GSState, cfg: Config) -> tuple[jax.Array, jax.Array]:
    """First part of :func:`gs_step`: ``(key, Xs0)``, the lane's next PRNG key and its sample points
    ``(ngrad - 1, n)`` (lane coordinates), to be evaluated by :func:`evaluate_samples` in any split."""
    key, sub = jax.random.split(s.key)
    return key, sample_points(s.x, sub, _radius(s, cfg), cfg)


def gs_update(value_and_grad: Callable, s: GSState, key: jax.Array, X: jax.Array, G: jax.Array, nev: jax.Array,
              cfg: Config) -> GSState:
    """Last part of :func:`gs_step`, from the bundle ``X, G (ngrad, n)`` (``x, g`` first) that cost ``nev``
    evaluations: the min-norm direction, its line search and the next state (PRNG ``key``)."""
    value_and_grad = in_lane_coordinates(value_and_grad, s.scale)
    n_radii = len(cfg.gs_radii)
    d = -min_norm_in_hull(G.T).d
    dn = jnp.linalg.norm(d)
    better = dn < s.dnorm
    small = dn <= cfg.normtol
    nondesc = ~(s.g @ d < 0)
    ls, _ = weak_wolfe(value_and_grad, s.x, s.f, s.g, d, c1=0.0, c2=0.0, fvalquit=cfg.fvalquit,
                       active=~small & ~nondesc, bounded=cfg.lower_bounds)
    it = s.it + 1
    progress = ls.f < s.fref - cfg.gs_stall_rtol * jnp.abs(s.fref)
    stall = jnp.where(progress, 0, s.stall + 1)
    stalled = (stall >= cfg.gs_stall) if cfg.gs_stall > 0 else jnp.bool_(False)
    next_r = small | nondesc | (it >= cfg.gs_maxit) | stalled
    ri = s.ri + next_r
    status = jnp.select([ls.quit, ls.fail == -1, ri >= n_radii],
                        [Status.FVALQUIT, Status.UNBOUNDED, DONE], RUNNING).astype(jnp.int32)
    return GSState(ls.x, ls.f, ls.g, key, ri, jnp.where(next_r, 0, it), s.iters + 1,
                   s.nevals + nev + ls.nevals, status,
                   jnp.where(better, X, s.X), jnp.where(better, G, s.G), jnp.where(better, dn, s.dnorm), s.scale,
                   jnp.where(progress | next_r, ls.f, s.fref), jnp.where(next_r, 0, stall).astype(jnp.int32))


def gs_step(value_and_grad: Callable, s: GSState, cfg: Config) -> GSState:
    """One gradient-sampling iteration at radius ``cfg.gs_radii[s.ri]``: :func:`gs_propose`, all samples in
    one :func:`evaluate_samples`, then :func:`gs_update`."""
    key, Xs0 = gs_propose(s, cfg)
    Xs, gs, nev = evaluate_samples(in_lane_coordinates(value_and_grad, s.scale), s.x, s.g, Xs0, cfg)
    X, G = jnp.concatenate([s.x[None], Xs]), jnp.concatenate([s.g[None], gs])
    return gs_update(value_and_grad, s, key, X, G, nev, cfg)


def gs_running(s: GSState) -> jax.Array:
    return s.status == RUNNING


def gs_run(value_and_grad: Callable, states: GSState, budget: jax.Array, cfg: Config) -> GSState:
    """At most ``budget`` GS iterations on every lane of the batched ``states``."""

    return run_lanes(lambda s: gs_step(value_and_grad, s, cfg), gs_running, states, budget, cfg.lane_batch)
