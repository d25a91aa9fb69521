"""Plots of a design: closed-loop singular values and the optimization history.

matplotlib is the optional extra ``plot`` (``pip install "hifoojax[plot]"``);
it is imported only when a plot is drawn.  Without a display (no ``DISPLAY``
or ``WAYLAND_DISPLAY`` on Linux) and without a backend chosen by the user,
the non-interactive Agg backend is selected, so plots can always be saved
with ``ax.figure.savefig("out.png")``.

Conventions: continuous time, frequencies in rad/s, singular values are
absolute gains (not dB) of the transfer function from ``w`` to ``z``.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

__all__ = ["plot_sigma", "plot_history", "frequency_grid", "sigma_response"]

_CL_COLOR = "tab:blue"
_OL_COLOR = "0.45"
_PEAK_COLOR = "tab:red"
_BOUND_COLOR = "tab:green"
_KIND_COLORS = {"randn": "tab:blue", "scaled": "tab:orange", "norm-scaled": "tab:red", "init": "tab:purple",
                "init+perturbation": "tab:cyan"}


# ---------------------------------------------------------------------------
# matplotlib, lazily
# ---------------------------------------------------------------------------


def _pyplot():
    """Import ``matplotlib.pyplot`` (Agg when there is no display); a clear error if it is missing."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "hifoojax plotting needs matplotlib, the optional extra 'plot': pip install \"hifoojax[plot]\""
        ) from exc
    headless = sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if headless and "MPLBACKEND" not in os.environ and "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---------------------------------------------------------------------------
# frequency responses (NumPy only)
# ---------------------------------------------------------------------------


def frequency_grid(poles, *, extra=(), points_per_decade: int = 60) -> np.ndarray:
    """A log-spaced grid in rad/s adapted to a set of poles, shape ``(N,)``, increasing, positive.

    It spans two decades below the smallest nonzero pole magnitude to two
    decades above the largest, and contains every pole's ``|Im p|`` and
    ``|p|`` (where lightly damped modes peak) and the positive finite
    frequencies in ``extra`` (e.g. the H-infinity peak).
    """
    poles = np.asarray(poles, dtype=complex).ravel()
    extra = np.asarray([w for w in np.ravel(extra) if np.isfinite(w) and w > 0], dtype=float)
    mags = np.abs(poles)
    mags = mags[np.isfinite(mags) & (mags > 1e-12)]
    ref = np.concatenate([mags, extra])
    if ref.size == 0:
        ref = np.array([1.0])
    lo, hi = ref.min() / 100.0, ref.max() * 100.0
    n = max(int(math.ceil(points_per_decade * math.log10(hi / lo))), 50)
    special = np.concatenate([np.abs(poles.imag), mags, extra])
    special = special[np.isfinite(special) & (special >= lo) & (special <= hi)]
    return np.unique(np.concatenate([np.geomspace(lo, hi, n), special]))


def sigma_response(A, B, C, D, omega) -> np.ndarray:
    """Singular values of ``C (j w I - A)^{-1} B + D`` at each ``w`` in ``omega`` (rad/s).

    Returns an ``(N, min(p, m))`` array, rows sorted in decreasing order;
    rows where ``j w`` is an eigenvalue of ``A`` are ``inf``.
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    omega = np.asarray(omega, dtype=float).ravel()
    n = A.shape[0]
    k = min(C.shape[0], B.shape[1])
    out = np.empty((omega.size, k))
    chunk = max(1, int(4e6 // max(n * n, 1)))  # bound the memory of the batched solve
    eye = np.eye(n)
    for s in range(0, omega.size, chunk):
        w = omega[s : s + chunk]
        M = 1j * w[:, None, None] * eye - A
        try:
            T = C @ np.linalg.solve(M, np.broadcast_to(B, (w.size,) + B.shape)) + D
            out[s : s + chunk] = np.linalg.svd(T, compute_uv=False)
        except np.linalg.LinAlgError:  # a pole on the grid: one frequency at a time
            for i, wi in enumerate(w):
                try:
                    Ti = C @ np.linalg.solve(M[i], B) + D
                    out[s + i] = np.linalg.svd(Ti, compute_uv=False)
                except np.linalg.LinAlgError:
                    out[s + i] = np.inf
    return out


# ---------------------------------------------------------------------------
# singular value plot
# ---------------------------------------------------------------------------


def _as_plant(plant):
    """What :func:`hifoojax.hifoo` accepts: a Plant, a bundled name, a file, or ``(StateSpace, nmeas, ncon)``."""
    from .data import resolve_plant

    return resolve_plant(plant)


def _peak(Acl, Bcl, Ccl, Dcl):
    """``(gamma, omega, certified)`` of the closed loop from :func:`hifoojax.hinfnorm`."""
    from .errors import NormNotCertifiedError
    from .objectives.hinf import hinf_info, hinfnorm

    try:
        gamma, omega = hinfnorm(Acl, Bcl, Ccl, Dcl)
        return float(gamma), float(omega), True
    except NormNotCertifiedError:
        info = hinf_info(Acl, Bcl, Ccl, Dcl)
        return float(info.gamma), float(info.omega), False


def _draw_sigmas(ax, omega, sig, *, color, label, linestyle="-", width=2.2):
    """Largest singular value thick, the others thin in the same colour (one legend entry each)."""
    sig = np.where(np.isfinite(sig) & (sig > 0), sig, np.nan)
    ax.plot(omega, sig[:, 0], color=color, lw=width, ls=linestyle, label=f"{label}: largest", zorder=3)
    if sig.shape[1] > 1:
        for i in range(1, sig.shape[1]):
            ax.plot(omega, sig[:, i], color=color, lw=0.8, ls=linestyle, alpha=0.55, zorder=2,
                    label=f"{label}: other {sig.shape[1] - 1}" if i == 1 else None)


def _fmt_freq(w: float) -> str:
    if w == 0:
        return "0 rad/s (DC)"
    if not np.isfinite(w):
        return "infinite frequency"
    return f"{w:.4g} rad/s"


def plot_sigma(plant, controller, *, bound=None, open_loop=False, omega=None, ax=None):
    """Closed-loop singular values ``sigma_i(T_zw(j w))`` against frequency, on log-log axes.

    Args:
        plant: an :class:`hifoojax.Plant`, a bundled name, a file, or ``(StateSpace, nmeas, ncon)``
            (as :func:`hifoojax.hifoo`).
        controller: an :class:`hifoojax.Controller` (positive feedback
            ``u = Ck xk + Dk y``).
        bound: optional float, drawn as a horizontal line, typically the
            full-order optimum ``hj.full_order_hinf(plant).gamma`` (no
            fixed-order controller can go below it).
        open_loop: also draw the open loop from ``w`` to ``z``
            ``(A, B1, C1, D11)`` (dashed, grey) for comparison.
        omega: optional frequencies in rad/s (positive); by default a grid
            chosen from the closed-loop (and open-loop) poles.  The H-infinity
            peak frequency is always added to the grid.
        ax: a matplotlib Axes to draw into; a new figure if ``None``.

    Returns:
        The matplotlib ``Axes``.  The H-infinity norm ``(gamma, omega_peak)``
        of :func:`hifoojax.hinfnorm` is marked; a peak at ``w = 0`` is drawn
        at the left edge, one at infinite frequency at the right edge.
    """
    from .systems.closed_loop import closed_loop

    plt = _pyplot()
    P = _as_plant(plant)
    Acl, Bcl, Ccl, Dcl = (np.asarray(M, dtype=float) for M in closed_loop(P, controller))
    cl_poles = np.linalg.eigvals(Acl)
    stable = bool(np.max(cl_poles.real) < 0)
    gamma, w_peak, certified = _peak(Acl, Bcl, Ccl, Dcl) if stable else (np.inf, np.nan, False)
    a = P.arrays()
    ol_poles = np.linalg.eigvals(a["A"])
    if omega is None:
        poles = np.concatenate([cl_poles, ol_poles]) if open_loop else cl_poles
        grid = frequency_grid(poles, extra=[w_peak])
    else:
        grid = np.asarray(omega, dtype=float).ravel()
        if np.any(~np.isfinite(grid)) or np.any(grid <= 0):
            raise ValueError("plot_sigma: omega must hold positive finite frequencies in rad/s")
        extra = [w_peak] if np.isfinite(w_peak) and w_peak > 0 else []
        grid = np.unique(np.concatenate([grid, extra]))

    if ax is None:
        _fig, ax = plt.subplots(figsize=(8, 5), layout="constrained")
    if open_loop:
        ol_sig = sigma_response(a["A"], a["B1"], a["C1"], a["D11"], grid)
        ol_unstable = bool(np.max(ol_poles.real) >= 0)
        ol_label = "open loop w→z" + (" (unstable)" if ol_unstable else "")
        _draw_sigmas(ax, grid, ol_sig, color=_OL_COLOR, label=ol_label, linestyle="--", width=1.8)
    cl_sig = sigma_response(Acl, Bcl, Ccl, Dcl, grid)
    _draw_sigmas(ax, grid, cl_sig, color=_CL_COLOR, label="closed loop w→z")

    if bound is not None and np.isfinite(float(bound)):
        ax.axhline(float(bound), color=_BOUND_COLOR, ls=":", lw=2,
                   label=f"full-order bound γ* = {float(bound):.5g}", zorder=1)
    if stable and np.isfinite(gamma):
        w_mark = w_peak if np.isfinite(w_peak) and w_peak > 0 else (grid[0] if w_peak == 0 else grid[-1])
        note = "" if certified else " (not certified)"
        ax.plot([w_mark], [gamma], "o", ms=9, mfc="none", mec=_PEAK_COLOR, mew=2, zorder=4,
                label=f"H∞ peak {gamma:.5g} at {_fmt_freq(w_peak)}{note}")
        ax.axvline(w_mark, color=_PEAK_COLOR, lw=0.8, alpha=0.5, zorder=1)

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(grid[0], grid[-1])
    _set_sigma_ylim(ax, cl_sig, gamma, bound, ol_sig if open_loop else None)
    ax.set_xlabel("frequency ω (rad/s)")
    ax.set_ylabel("singular values of T_zw(jω) (absolute gain)")
    ax.grid(True, which="major", alpha=0.4)
    ax.grid(True, which="minor", alpha=0.12)
    name = P.name or "plant"
    value = f"‖T_zw‖∞ = {gamma:.6g}" if stable else "closed loop UNSTABLE"
    ax.set_title(f"{name}, controller order {controller.order}: {value}")
    ax.legend(loc="best", fontsize=9, framealpha=0.9)
    return ax


def _set_sigma_ylim(ax, cl_sig, gamma, bound, ol_sig=None):
    """Top above the peak, the bound and (up to 100x the closed loop) the open loop; bottom at most
    six decades below the top (tinier singular values are clipped)."""
    vals = [v for v in (gamma, None if bound is None else float(bound)) if v is not None and np.isfinite(v) and v > 0]
    finite = cl_sig[np.isfinite(cl_sig) & (cl_sig > 0)]
    top = max(vals + ([float(finite.max())] if finite.size else [1.0]))
    if ol_sig is not None:
        ol = ol_sig[:, 0][np.isfinite(ol_sig[:, 0]) & (ol_sig[:, 0] > 0)]
        if ol.size:
            top = max(top, min(float(ol.max()), 100.0 * top))
    low = float(finite.min()) if finite.size else top * 1e-3
    ax.set_ylim(max(low / 1.5, top * 1e-6), top * 2.0)


# ---------------------------------------------------------------------------
# optimization history
# ---------------------------------------------------------------------------


def _history_of(history):
    """Accept the history dict or anything with a ``.history`` attribute (a HifooResult)."""
    h = getattr(history, "history", history)
    if not isinstance(h, dict) or not any(k in h for k in ("stage1", "stage2")):
        raise ValueError('plot_history: expected a dict {"stage1": [...], "stage2": [...]} (HifooResult.history)')
    return h


def _best_curve(entry):
    """``(evaluations, best f so far)`` of one start, non-finite values dropped."""
    ev = np.asarray(entry.get("evaluations", []), dtype=float)
    f = np.asarray(entry.get("f", []), dtype=float)
    m = min(ev.size, f.size)
    ev, f = ev[:m], f[:m]
    keep = np.isfinite(f) & np.isfinite(ev)
    ev, f = ev[keep], f[keep]
    if f.size:
        f = np.minimum.accumulate(f)
    return ev, f


def _draw_stage(ax, entries, *, log: bool, best_label: str):
    """One line per start (colour = kind of start); the start with the lowest final value drawn bold."""
    curves = [(e, *_best_curve(e)) for e in entries]
    curves = [c for c in curves if c[2].size]
    if not curves:
        ax.text(0.5, 0.5, "no start ran in this stage", ha="center", va="center", transform=ax.transAxes)
        return None
    win = min(range(len(curves)), key=lambda i: curves[i][2][-1])
    seen = set()
    for i, (e, ev, f) in enumerate(curves):
        kind = str(e.get("kind", "start"))
        color = _KIND_COLORS.get(kind, "tab:gray")
        label = f"{kind} starts" if kind not in seen else None
        seen.add(kind)
        ax.plot(ev, f, color=color, lw=1.0, alpha=0.65, label=label, drawstyle="steps-post",
                marker="." if ev.size <= 30 else None, ms=5)
    e, ev, f = curves[win]
    ax.plot(ev, f, color="black", lw=2.2, drawstyle="steps-post", zorder=4, ms=4,
            marker="o" if ev.size <= 30 else None, label=f"best: start {e.get('start', win)} ({e.get('kind', '?')})")
    ax.plot([ev[-1]], [f[-1]], "*", color=_PEAK_COLOR, ms=12, zorder=5, label=f"{best_label} {f[-1]:.6g}")
    values = np.concatenate([c[2] for c in curves])
    if log and np.all(values > 0):
        _plain_log_yaxis(ax, values)
    return f[-1]


def _plain_log_yaxis(ax, values):
    """Log y axis labelled with plain numbers (0.2, 3, 20) rather than 2x10^-1.

    Minor ticks are labelled when ``values`` span less than a decade, only
    the 2s and 5s up to two decades, and not at all beyond.
    """
    from matplotlib import ticker

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _pos: f"{v:.3g}"))
    span = np.log10(np.max(values) / np.min(values)) if np.size(values) else 0.0
    keep = None if span < 1 else ((2, 5) if span < 2 else ())

    def minor(v, _pos):
        lead = int(round(v / 10 ** np.floor(np.log10(v))))
        return f"{v:.3g}" if keep is None or lead in keep else ""

    ax.yaxis.set_minor_formatter(ticker.FuncFormatter(minor))


def plot_history(history, ax=None, *, title=None):
    """Optimization history: best objective value against cumulative evaluations, one line per start.

    Args:
        history: ``HifooResult.history`` (or the result itself): a dict
            ``{"stage1": [...], "stage2": [...]}``, each a list with one entry
            per start that ran in that stage, each entry a dict ``{"start":
            int, "kind": str, "evaluations": list[int] (cumulative, after each
            iteration), "f": list[float] (objective after each iteration)}``.
        ax: ``None`` (a new figure) or a pair of Axes ``(stage 1, stage 2)``.
        title: optional figure title (default: built from a HifooResult if one is given).

    Returns:
        A length-2 NumPy array of Axes: stage 1 (spectral abscissa, 1/s,
        linear axis, the stability line ``alpha = 0`` dashed) and stage 2
        (H-infinity norm, log axis).
    """
    plt = _pyplot()
    h = _history_of(history)
    if ax is None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), layout="constrained")
    else:
        axes = np.ravel(np.asarray(ax, dtype=object))
        if axes.size != 2:
            raise ValueError("plot_history: ax must be None or two Axes (stage 1, stage 2)")
        fig = axes[0].figure
    axes = np.asarray(axes, dtype=object).ravel()
    a1, a2 = axes
    _draw_stage(a1, h.get("stage1") or [], log=False, best_label="lowest abscissa")
    a1.axhline(0.0, color="0.3", ls="--", lw=1, label="stability boundary α = 0")
    a1.set_title("stage 1: stabilization (spectral abscissa)")
    a1.set_xlabel("cumulative objective evaluations (per start)")
    a1.set_ylabel("best spectral abscissa α so far (1/s)")
    stage2 = list(h.get("stage2") or [])
    _draw_stage(a2, stage2, log=True, best_label="lowest norm")
    a2.set_title("stage 2: performance (H∞ norm)")
    a2.set_xlabel("cumulative objective evaluations (per start)")
    a2.set_ylabel("best closed-loop H∞ norm so far")
    from matplotlib import ticker

    for a in (a1, a2):
        a.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
        a.grid(True, which="major", alpha=0.4)
        a.grid(True, which="minor", alpha=0.12)
        handles, _labels = a.get_legend_handles_labels()
        if handles:
            # below the panel: the curves fill the axes, a legend inside would hide some of them
            a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=8, frameon=False)
    if title is None and hasattr(history, "history"):
        r = history
        title = f"{r.plant_name or 'plant'}, controller order {r.order}: H∞ norm {r.value:.6g} ({r.status.value})"
    if title:
        fig.suptitle(title)
    return axes
