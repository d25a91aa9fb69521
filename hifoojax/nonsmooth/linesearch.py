"""Weak Wolfe line search (bisection/doubling), as a ``lax.while_loop``.

For a search direction ``d`` from ``x0`` with ``g0d = grad f(x0)^T d < 0``, a
trial step ``t`` is

* **too far** if ``not f(x0 + t d) < f0 + c1 t g0d`` (NaN and +inf included) or the
  gradient there is not finite;
* **not far enough** if ``not grad f(x0 + t d)^T d > c2 g0d``;
* accepted otherwise, or at once when ``f < fvalquit``; a trial with ``f = -inf``
  is accepted at once with ``fail = -1`` (unbounded below).

Start at ``t = 1`` with the bracket ``[alpha, beta] = [0, inf]``; "too far" sets
``beta = t``, "not far enough" sets ``alpha = t`` (and records that point); the
next trial is ``(alpha + beta) / 2`` once ``beta < inf``, else ``2 alpha``.
At most ``max(30, round(log2(1e5 ||d||)))`` bisections and
``max(10, round(log2(1e5 / ||d||)))`` expansions.  On exhaustion the ``alpha``
point is returned (``alpha = 0`` means no move) with ``fail = 1`` if bracketed
and ``fail = -1`` if never bracketed (f may be unbounded below).  The returned
point therefore always has ``f < f0`` strictly or is ``x0`` itself, so a
region where ``f = +inf`` is never entered.

With ``bounded=True`` each trial calls ``value_and_grad(x, bound)`` with
``bound = max(f0 + c1 t g0d, fvalquit)``, the level below which the trial
must fall to count: a function that knows early that its value is at least
``bound`` may return any value in ``[bound, f(x)]`` (and any gradient).  Such
a trial is "too far" either way, and a too-far trial's value is never used,
so the iterates are those of exact evaluations.

A search can be **suspended** after ``max_evals`` trials (a traced bound, so
one compiled program serves any bound) and resumed later from its
:class:`SearchState`: the resumed search makes exactly the same trials as an
uninterrupted one, so splitting a run into short chunks (for time limits and
Ctrl-C) does not change its result.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class LineSearchResult(NamedTuple):
    """``t`` accepted step; ``x (n,)``, ``f``, ``g (n,)`` at ``x0 + t d``;
    ``fail`` (0 ok, 1 bracketed but Wolfe not met, -1 never bracketed);
    ``quit`` (``f < fvalquit`` reached); ``nevals`` function+gradient evaluations."""

    t: jax.Array
    x: jax.Array
    f: jax.Array
    g: jax.Array
    fail: jax.Array
    quit: jax.Array
    nevals: jax.Array


class SearchState(NamedTuple):
    """Where a line search stands: next trial ``t``, bracket ``[alpha, beta]``,
    the alpha point ``x, f, g``, bisection/expansion counts, ``done``/``fail``/
    ``quit`` flags and ``nevals`` trials so far."""

    t: jax.Array
    alpha: jax.Array
    beta: jax.Array
    x: jax.Array
    f: jax.Array
    g: jax.Array
    nbisect: jax.Array
    nexpand: jax.Array
    done: jax.Array
    fail: jax.Array
    quit: jax.Array
    nevals: jax.Array


def search_start(x0: jax.Array, f0: jax.Array, g0: jax.Array, active: jax.Array | bool = True) -> SearchState:
    """A fresh search from ``x0``: ``t = 1``, bracket ``[0, inf]``; ``active=False`` is already done."""
    dt = x0.dtype
    return SearchState(
        t=jnp.asarray(1.0, dt), alpha=jnp.asarray(0.0, dt), beta=jnp.asarray(jnp.inf, dt),
        x=x0, f=f0, g=g0, nbisect=jnp.int32(0), nexpand=jnp.int32(0),
        done=~jnp.asarray(active, bool), fail=jnp.int32(0), quit=jnp.bool_(False), nevals=jnp.int32(0),
    )


def weak_wolfe(
    value_and_grad: Callable,
    x0: jax.Array,
    f0: jax.Array,
    g0: jax.Array,
    d: jax.Array,
    *,
    c1: float = 0.0,
    c2: float = 0.5,
    fvalquit: float = -jnp.inf,
    active: jax.Array | bool = True,
    resume: SearchState | None = None,
    max_evals: jax.Array | int | None = None,
    bounded: bool = False,
) -> tuple[LineSearchResult, SearchState]:
    """Weak Wolfe line search from ``x0 (n,)`` along ``d (n,)``.

    ``value_and_grad(x) -> (f, g)``.  ``f0, g0`` are the value and gradient at
    ``x0``.  With ``active=False`` nothing is evaluated and ``x0`` is returned
    (``fail = 0``), which lets a vmapped caller skip lanes cheaply.

    ``resume`` continues a suspended search (same ``x0, f0, g0, d``; ``active``
    is then ignored); ``max_evals`` bounds the trials made in this call.
    ``bounded``: pass each trial's acceptance level to ``value_and_grad`` (see the module).
    Returns ``(result, state)``: while ``state.done`` is False the search was
    suspended and ``result`` is not yet meaningful.
    """
    g0d = g0 @ d
    dn = jnp.linalg.norm(d)
    safe = jnp.where(dn > 0, dn, 1.0)
    nbmax = jnp.where(dn > 0, jnp.maximum(30, jnp.round(jnp.log2(1e5 * safe))), 30).astype(jnp.int32)
    nemax = jnp.where(dn > 0, jnp.maximum(10, jnp.round(jnp.log2(1e5 / safe))), 10).astype(jnp.int32)
    init = search_start(x0, f0, g0, active) if resume is None else resume
    limit = jnp.iinfo(jnp.int32).max if max_evals is None else max_evals

    def body(c):
        s, calls = c
        xt = x0 + s.t * d
        if bounded:
            ft, gt = value_and_grad(xt, jnp.maximum(f0 + c1 * s.t * g0d, fvalquit))
        else:
            ft, gt = value_and_grad(xt)
        gfinite = jnp.all(jnp.isfinite(gt))
        quit = (ft < fvalquit) & jnp.isfinite(ft) & gfinite
        toofar = ~(ft < f0 + c1 * s.t * g0d) | ~gfinite
        notfar = ~toofar & ~(gt @ d > c2 * g0d)
        minus_inf = ft == -jnp.inf  # unbounded below: accepted, with fail = -1
        accept = quit | minus_inf | (~toofar & ~notfar)
        take = accept | notfar  # record the trial point as the alpha point
        alpha = jnp.where(take, s.t, s.alpha)
        beta = jnp.where(toofar & ~quit, s.t, s.beta)
        x = jnp.where(take, xt, s.x)
        f = jnp.where(take, ft, s.f)
        g = jnp.where(take, gt, s.g)
        bracketed = beta < jnp.inf
        can_bisect = s.nbisect < nbmax
        can_expand = s.nexpand < nemax
        exhausted = ~accept & jnp.where(bracketed, ~can_bisect, ~can_expand)
        t_next = jnp.where(bracketed, 0.5 * (alpha + beta), 2.0 * alpha)
        step_b = ~accept & ~exhausted & bracketed
        step_e = ~accept & ~exhausted & ~bracketed
        fail = jnp.where(exhausted, jnp.where(bracketed, 1, -1), jnp.where(minus_inf, -1, 0)).astype(jnp.int32)
        new = SearchState(
            t=t_next, alpha=alpha, beta=beta, x=x, f=f, g=g,
            nbisect=s.nbisect + step_b, nexpand=s.nexpand + step_e,
            done=accept | exhausted, fail=fail, quit=quit, nevals=s.nevals + 1,
        )
        return new, calls + 1

    s, _ = jax.lax.while_loop(lambda c: ~c[0].done & (c[1] < limit), body, (init, jnp.int32(0)))
    return LineSearchResult(s.alpha, s.x, s.f, s.g, s.fail, s.quit, s.nevals), s
