"""Static (hashable) solver configuration shared by the BFGS and GS state machines."""

from __future__ import annotations

from typing import NamedTuple


class Config(NamedTuple):
    """Resolved options; hashable so that jitted programs are cached per config.

    See :func:`hifoojax.nonsmooth.minimize` for the meaning and defaults.
    ``lbfgs`` is True when the limited-memory update is used (``n > 100``).
    """

    normtol: float
    evaldist: float
    maxit: int
    ngrad: int
    gs_radii: tuple
    gs_maxit: int
    gradient_sampling: bool
    gs_start: str
    fvalquit: float
    history: bool
    lbfgs: bool
    lbfgs_memory: int
    qp_method: str
    gs_ladder: int
    lane_batch: int | None = None
    gs_within: float = float("inf")  # host-side: which starts gradient sampling takes (see minimize)
    lower_bounds: bool = False  # fun(x, *args, bound=b) may return a value in [b, f(x)] when f(x) >= b
    # gradient-sampling points are evaluated with bound = -SAMPLE_BOUND (any lower bound of f at that point,
    # and its gradient: only the gradients of the samples enter the bundle)
    sample_lower_bounds: bool = False
    gs_unless_fvalquit: bool = False  # host-side: no gradient sampling once some start reached fvalquit
    race_after: int = 0  # host-side: after this many BFGS iterations (0: never) only the starts ...
    race_within: float = float("inf")  # ... within this share of the best value go on (see minimize)
    gs_stall: int = 0  # end a GS radius after this many iterations (0: never) that together ...
    gs_stall_rtol: float = 0.0  # ... lowered f by at most gs_stall_rtol |f|


def in_lane_coordinates(value_and_grad, scale):
    """``value_and_grad`` of ``z -> f(scale * z)``: a lane's own coordinates ``z = x / scale``.

    ``scale (n,)`` is positive; gradients are ``scale * grad f(x)``.  A lane
    works in these coordinates throughout (steps, bundle, samples, certificate),
    which is a diagonal change of metric of the whole method.
    """

    def vg(z, *bound):
        f, g = value_and_grad(scale * z, *bound)
        return f, scale * g

    return vg


def map_lanes(one, states, lane_batch: int | None, *per_lane):
    """Apply the per-start loop ``one(lane, *args)`` to every lane of the batched pytree ``states``.

    ``per_lane`` arrays have a leading lane axis; lane ``i`` gets their ``i``-th rows.

    ``lane_batch=None`` vmaps all lanes: every lane then waits for the slowest
    one, which is right for cheap, uniform functions.  ``lane_batch=1`` runs
    the lanes one after the other (a ``fori_loop``) inside the same compiled
    program: for expensive functions whose per-lane cost does not shrink with
    batching on CPU (H-infinity norms of small closed loops) it avoids paying
    for idle lanes.
    """
    import jax

    if lane_batch is None:
        return jax.vmap(one)(states, *per_lane)
    if int(lane_batch) != 1:
        raise ValueError("lane_batch must be None (vmap all starts) or 1 (one start after the other)")
    lanes = jax.tree_util.tree_leaves(states)[0].shape[0]

    def body(i, out):
        lane = jax.tree_util.tree_map(lambda a: a[i], states)
        return jax.tree_util.tree_map(lambda o, v: o.at[i].set(v), out, one(lane, *(a[i] for a in per_lane)))

    return jax.lax.fori_loop(0, lanes, body, states)


def run_lanes(step, running, states, budget, lane_batch: int | None):
    """Iterate ``step`` on every lane while ``running(lane)`` holds, at most ``budget`` times.

    ``budget`` is a traced int32, a scalar for all lanes or ``(B,)`` per lane
    (a lane given 0 does nothing in this call).
    """
    import jax
    import jax.numpy as jnp

    def one(s, b):
        def cond(c):
            return running(c[0]) & (c[1] < b)

        def body(c):
            return step(c[0]), c[1] + 1

        return jax.lax.while_loop(cond, body, (s, jnp.int32(0)))[0]

    lanes = jax.tree_util.tree_leaves(states)[0].shape[0]
    budgets = jnp.broadcast_to(jnp.asarray(budget, jnp.int32), (lanes,))
    return map_lanes(one, states, lane_batch, budgets)
