"""Gradient sampling (Burke, Lewis & Overton) as an init/step/terminate state machine.

Per iteration at radius ``r``: ``ngrad - 1`` points uniform in the box
``x + r (U - 1/2)`` (as HANSO), all evaluated in one ``vmap(value_and_grad)``
call; samples with non-finite value or gradient are pulled back towards ``x``
along ``x + 2^-j (x_s - x)``, one rung at a time for all samples at once,
keeping the first finite rung (after
``cfg.gs_ladder`` rungs a sample is replaced by ``x`` itself).  The direction
is minus the min-norm element of the convex hull of ``{g(x)} U {g(x_s)}``,
followed by a weak Wolfe search with ``c1 = c2 = 0``.  A radius ends when
``||d|| <= normtol``, when ``-d`` is not a descent direction, or after
``gs_maxit`` iterations; radii are used in decreasing order, each continuing
from the previous end point.  f never increases.  The sample set with the
smallest ``||d||`` is kept for the certificate.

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
    best sample set ``X, G (ngrad, n)`` with its ``dnorm``; all in the lane's
    coordinates ``z = x_f / scale`` (``scale (n,)``, see
    :func:`~.config.in_lane_coordinates`)."""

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


def gs_init(x: jax.Array, f: jax.Array, g: jax.Array, key: jax.Array, active: jax.Array, cfg: Config,
            scale: jax.Array | None = None) -> GSState:
    """State at a BFGS end point (``x``, ``g`` in the lane's coordinates, ``scale`` default ones);
    ``active=False`` (or non-finite f) makes the lane a no-op."""
    scale = jnp.ones_like(x) if scale is None else jnp.asarray(scale, x.dtype)
    N = cfg.ngrad
    run = jnp.asarray(active, bool) & jnp.isfinite(f)
    return GSState(x, f, g, key, jnp.int32(0), jnp.int32(0), jnp.int32(0), jnp.int32(0),
                   jnp.where(run, RUNNING, DONE).astype(jnp.int32),
                   jnp.broadcast_to(x, (N,) + x.shape), jnp.broadcast_to(g, (N,) + g.shape), jnp.asarray(jnp.inf),
                   scale)


def _finite(f: jax.Array, g: jax.Array) -> jax.Array:
    return jnp.isfinite(f) & jnp.all(jnp.isfinite(g), axis=-1)


def sample_bundle(value_and_grad: Callable, x: jax.Array, g: jax.Array, key: jax.Array, r, cfg: Config):
    """``(X, G, nevals)``: ``X, G (ngrad, n)`` with ``(x, g)`` first, then the samples.

    Rung ``j = 0, 1, ..., gs_ladder`` evaluates ``x + 2^-j (x_s - x)`` for all
    ``ngrad - 1`` samples in one vmapped call (rung 0 is the samples themselves)
    and keeps it for the samples that were not yet finite; the loop stops once
    all are finite.  A single evaluation site keeps the compiled program small
    (one vmapped copy of ``f`` instead of two).
    """
    n = x.shape[0]
    m = cfg.ngrad - 1
    vg = jax.vmap(value_and_grad)
    U = jax.random.uniform(key, (m, n), dtype=x.dtype)
    Xs0 = x + r * (U - 0.5)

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
        return Xs, gs, ok | found, j + 1, nev + m

    init = (Xs0, jnp.zeros_like(Xs0), jnp.zeros((m,), bool), jnp.int32(0), jnp.int32(0))
    Xs, gs, ok, _, nev = jax.lax.while_loop(cond, body, init)
    Xs = jnp.where(ok[:, None], Xs, x)
    gs = jnp.where(ok[:, None], gs, g)
    return jnp.concatenate([x[None], Xs]), jnp.concatenate([g[None], gs]), nev


def gs_step(value_and_grad: Callable, s: GSState, cfg: Config) -> GSState:
    """One gradient-sampling iteration at radius ``cfg.gs_radii[s.ri]``."""
    value_and_grad = in_lane_coordinates(value_and_grad, s.scale)
    radii = jnp.asarray(cfg.gs_radii, s.x.dtype)
    r = radii[jnp.minimum(s.ri, radii.shape[0] - 1)]
    key, sub = jax.random.split(s.key)
    X, G, nev = sample_bundle(value_and_grad, s.x, s.g, sub, r, cfg)
    d = -min_norm_in_hull(G.T).d
    dn = jnp.linalg.norm(d)
    better = dn < s.dnorm
    small = dn <= cfg.normtol
    nondesc = ~(s.g @ d < 0)
    ls, _ = weak_wolfe(value_and_grad, s.x, s.f, s.g, d, c1=0.0, c2=0.0, fvalquit=cfg.fvalquit,
                       active=~small & ~nondesc, bounded=cfg.lower_bounds)
    it = s.it + 1
    next_r = small | nondesc | (it >= cfg.gs_maxit)
    ri = s.ri + next_r
    status = jnp.select([ls.quit, ls.fail == -1, ri >= radii.shape[0]],
                        [Status.FVALQUIT, Status.UNBOUNDED, DONE], RUNNING).astype(jnp.int32)
    return GSState(ls.x, ls.f, ls.g, key, ri, jnp.where(next_r, 0, it), s.iters + 1,
                   s.nevals + nev + ls.nevals, status,
                   jnp.where(better, X, s.X), jnp.where(better, G, s.G), jnp.where(better, dn, s.dnorm), s.scale)


def gs_running(s: GSState) -> jax.Array:
    return s.status == RUNNING


def gs_run(value_and_grad: Callable, states: GSState, budget: jax.Array, cfg: Config) -> GSState:
    """At most ``budget`` GS iterations on every lane of the batched ``states``."""

    return run_lanes(lambda s: gs_step(value_and_grad, s, cfg), gs_running, states, budget, cfg.lane_batch)
