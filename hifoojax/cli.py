"""Command line: ``hifoojax list | solve | orders | fullorder``.

Examples::

    hifoojax list
    hifoojax solve AC8 --order 0 --restarts 10 --json ac8.json --plot ac8.png
    hifoojax orders ENNS --orders 1-3
    hifoojax fullorder HE1

Results go to stdout, progress and error messages to stderr.
Exit codes: 0 success; 1 nothing could be stabilized; 2 bad input (one-line reason on stderr);
130 interrupted (Ctrl-C; the best verified controller found so far is still printed and written).
A time limit that stops the run early is not an error (0, with a note on stderr).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys

import numpy as np

EXIT_OK, EXIT_NOT_STABILIZED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

#: Plants up to this many states get the full-order bound in ``solve`` (a Riccati/LMI solve, seconds).
FULL_ORDER_MAX_STATES = 30

_STAGE_LABELS = {"stage1": "stage 1 (abscissa)", "stage2": "stage 2 (H-inf)", "polish": "polish", "verify": "verify"}


class BadInput(Exception):
    """A user error detected by the CLI itself (exit code 2)."""


# ---------------------------------------------------------------------------
# argument parsing
# ---------------------------------------------------------------------------


def _int_at_least(lo: int, what: str):
    """An argparse type: an integer ``>= lo`` (``what`` names it in the error)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1, "positive")
_nonneg_int = _int_at_least(0, "non-negative")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}") from None
    if not v > 0 or not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return v


def parse_orders(text: str) -> list[int]:
    """``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``"1,3,5-6"`` -> ``[1, 3, 5, 6]`` (increasing, no repeats)."""
    out: list[int] = []
    for part in text.replace(" ", "").split(","):
        try:
            if "-" in part:
                a, b = part.split("-")
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise argparse.ArgumentTypeError(f"bad order list {text!r}: use e.g. 0-4 or 1,3,5") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"bad order list {text!r}: orders are non-negative integers")
    if out != sorted(set(out)):
        raise argparse.ArgumentTypeError(f"bad order list {text!r}: orders must increase (continuation)")
    return out


def _add_search_options(p: argparse.ArgumentParser, per: str) -> None:
    p.add_argument("plant", help="a bundled plant name (AC8, HE1, ENNS, ...; see 'hifoojax list') or a .npz/.mat file")
    p.add_argument("--restarts", type=_positive_int, default=10, metavar="R",
                   help="random starting points (default 10)")
    p.add_argument("--seed", type=_nonneg_int, default=0, metavar="S",
                   help="seed of the random starts: same seed, same controller (default 0)")
    p.add_argument("--time-limit", type=_positive_float, default=None, metavar="T",
                   help=f"wall-clock seconds {per}, compilation included (default: none)")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="W",
                   help="threads that run groups of starts at the same time (default: the usable cores; "
                   "the result does not depend on it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="hifoojax",
        description="Fixed-order H-infinity controller design by nonsmooth optimization (HIFOO in JAX). "
        "Continuous time, positive feedback u = Ck xk + Dk y.",
        epilog="exit codes: 0 success, 1 nothing could be stabilized, 2 bad input, 130 interrupted",
    )
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    sub.add_parser("list", help="the bundled plants (COMPleib and ENNS) and their sizes",
                   description="List the bundled plants: states nx, inputs w (nw), controls u (nu), "
                   "regulated outputs z (nz), measurements y (ny).")
    s = sub.add_parser("solve", help="design a controller of one order",
                       description="Design a fixed-order H-infinity controller and print its verified "
                       "closed-loop norm, the full-order bound (nx <= 30), the spectral abscissa, the "
                       "optimizer's certificate and the controller matrices.",
                       epilog="exit codes: 0 success, 1 nothing could be stabilized, 2 bad input, 130 interrupted")
    _add_search_options(s, "for the design")
    s.add_argument("--order", type=_nonneg_int, default=0, metavar="N",
                   help="controller order (0 = static output feedback; default 0)")
    s.add_argument("--json", metavar="OUT.json", help="write the full result as JSON to this file")
    s.add_argument("--plot", metavar="OUT.png",
                   help="save the closed-loop singular value plot here and the optimization history "
                   "next to it as OUT_history.png (needs matplotlib: pip install 'hifoojax[plot]')")
    o = sub.add_parser("orders", help="order-continuation table (each order warm-started from the previous)",
                       description="Design controllers of increasing order, each started from the previous "
                       "order's controller, and print the table of verified norms.",
                       epilog="exit codes: 0 success, 1 nothing could be stabilized, 2 bad input, 130 interrupted")
    _add_search_options(o, "per order")
    o.add_argument("--orders", type=parse_orders, default=parse_orders("0-2"), metavar="LIST",
                   help="orders, e.g. 0-4 or 1,3,5 (increasing; default 0-2)")
    f = sub.add_parser("fullorder", help="the full-order H-infinity optimum (a lower bound for every order; "
                       "when gamma(eps) does not settle only an interval is known)",
                       description="Compute the optimal H-infinity norm over controllers of the plant's order "
                       "(Riccati gamma-iteration or LMI).",
                       epilog="exit codes: 0 success, 1 not stabilizable/detectable or no optimum found, 2 bad input, 130 interrupted")
    f.add_argument("plant", help="a bundled plant name or a .npz/.mat file")
    return ap


# ---------------------------------------------------------------------------
# progress (tqdm on stderr)
# ---------------------------------------------------------------------------


class Progress:
    """A ``progress=`` callback for :func:`hifoojax.hifoo`: one tqdm bar per stage on stderr.

    Each event is a dict with ``stage`` ("stage1", "stage2", "polish",
    "verify"), ``done`` and ``total`` (starts finished / run in this stage),
    ``best`` (best objective so far in this stage, inf if none),
    ``elapsed`` (seconds since hifoo started), in the polish ``round`` (from 1;
    each round gets its own bar, "polish (round 2)" and so on) and, from the
    optimizer, ``phase`` ("bfgs" or "gs": gradient sampling gets its own bar,
    "stage 2 (H-inf), gradient sampling", as its count of starts differs).

    With ``orders`` (the list given to :func:`hifoojax.hifoo_orders`) each bar
    is labelled with its order: a new order begins when ``stage1`` follows
    another stage.
    """

    def __init__(self, prefix: str = "", enabled: bool = True, stream=None, orders=None):
        self.prefix = prefix
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.orders = list(orders) if orders is not None else None
        self._order_index = -1
        self._bar = None
        self._stage = None
        self._last_stage = None
        self._round = None
        self._phase = None

    def __call__(self, event: dict) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        stage = event.get("stage", "?")
        total = int(event.get("total") or 0)
        done = int(event.get("done") or 0)
        same_stage = self._bar is not None and stage == self._stage
        round_ = event.get("round")  # (the polish's rounds, from 1: a bar each)
        phase = event.get("phase")  # ("bfgs" or "gs": gradient sampling runs fewer starts, a bar of its own)
        # Within a stage the optimizer goes from BFGS to gradient sampling; the count of finished starts
        # falling otherwise, or BFGS after gradient sampling, is the same stage again (the next order).
        new_phase = same_stage and phase == "gs" and self._phase != "gs"
        restarted = same_stage and not new_phase and (done < self._bar.n or (self._phase == "gs" and phase != "gs"))
        new_round = same_stage and round_ != self._round
        if stage != self._stage or self._bar is None or restarted or new_round or new_phase:
            if stage == "stage1" and (self._last_stage != "stage1" or restarted):
                self._order_index += 1
            if self._stage == "verify":  # (a verification bar left open ends when the next stage begins)
                self.finish()
            self.close()
            self._stage = self._last_stage = stage
            label = _STAGE_LABELS.get(stage, str(stage))
            if round_ is not None and round_ > 1:
                label += f" (round {round_})"
            if phase == "gs":
                label += ", gradient sampling"
            self._round, self._phase = round_, phase
            prefix = self.prefix
            if self.orders is not None and 0 <= self._order_index < len(self.orders):
                prefix += f"order {self.orders[self._order_index]}: "
            self._bar = tqdm(total=total, desc=f"{prefix}{label}", unit="start", file=self.stream,
                             leave=True, dynamic_ncols=True, mininterval=0.2,
                             bar_format="{desc}: |{bar}| {n_fmt}/{total_fmt} starts{postfix}")
        bar = self._bar
        if total and bar.total != total:
            bar.total = total
        bar.n = done
        best = event.get("best", float("inf"))
        elapsed = f"{float(event.get('elapsed', 0.0)):.1f} s elapsed"
        if best is not None and np.isfinite(best):
            bar.set_postfix_str(f"best {best:.6g}, {elapsed}", refresh=False)
        else:
            bar.set_postfix_str(elapsed, refresh=False)
        bar.refresh()

    def finish(self) -> None:
        """Mark the current stage complete (hifoo returned) and close its bar."""
        if self._bar is not None:
            self._bar.n = self._bar.total or self._bar.n
            self._bar.refresh()
        self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._stage = None


def _hifoo_kwargs(progress: Progress, workers: int | None = None) -> dict:
    """``{"progress": progress}`` if this hifoo accepts a progress callback, and ``options={"workers": W}``
    when ``--workers`` was given."""
    import hifoojax as hj

    kw = {}
    if progress.enabled and "progress" in inspect.signature(hj.hifoo).parameters:
        kw["progress"] = progress
    if workers is not None:
        kw["options"] = {"workers": workers}
    return kw


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------


def _load(name):
    import hifoojax as hj

    if (name.lower().endswith((".npz", ".mat"))) and not os.path.isfile(name):
        raise BadInput(f"plant file {name!r} does not exist")
    return hj.load_plant(name)


def _check_output(path: str | None, what: str) -> None:
    if path is None:
        return
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise BadInput(f"{what}: directory {d!r} does not exist")


def _history_path(png: str) -> str:
    root, ext = os.path.splitext(png)
    return f"{root}_history{ext or '.png'}"


def _fmt(v) -> str:
    return f"{v:.8g}" if np.isfinite(v) else str(v)


def cmd_list(_a) -> int:
    import hifoojax as hj

    print(f"{'name':8s} {'nx':>4s} {'nw':>3s} {'nu':>3s} {'nz':>3s} {'ny':>3s}")
    for name, d in hj.plant_sizes().items():
        print(f"{name:8s} {d['nx']:4d} {d['nw']:3d} {d['nu']:3d} {d['nz']:3d} {d['ny']:3d}")
    return EXIT_OK


def full_order_bound(plant):
    """``(gamma, note)``: the full-order optimum when cheap (nx <= 30), else ``(None, reason)``."""
    import hifoojax as hj
    from hifoojax.synthesis.fullorder import FullOrderError

    if plant.nx > FULL_ORDER_MAX_STATES:
        return None, f"not computed (nx = {plant.nx} > {FULL_ORDER_MAX_STATES}; use 'hifoojax fullorder')"
    import warnings

    try:
        with warnings.catch_warnings():  # (about its controller, which this report does not use)
            warnings.simplefilter("ignore", hj.HifooWarning)
            r = hj.full_order_hinf(plant)
    except FullOrderError as exc:
        return None, f"unavailable ({_one_line(exc)})"
    if not r.gamma_is_optimum:  # gamma is then an upper bound of the optimum, not a bound for fixed orders
        return None, (f"not determined: the optimum lies in [{r.lower_bound:.8g}, {r.gamma:.8g}] "
                      f"(gamma(eps) had not settled; {r.method}, {r.time:.2f} s)")
    return r.gamma, f"{r.method}, {r.time:.2f} s"


def summary(res, plant, bound, bound_note) -> str:
    """The human-readable report of ``solve`` (value, bound, abscissa, certificate, controller)."""
    lines = [
        f"plant {plant.name}: nx={plant.nx} nw={plant.nw} nu={plant.nu} nz={plant.nz} ny={plant.ny}",
        f"controller order {res.order}, status {res.status.value}, {len(res.starts)} starts, "
        f"{res.timings.get('total', float('nan')):.2f} s",
        ("H-infinity norm:              not computed: its verification would end far past the time limit"
         if np.isnan(res.value) else
         "H-infinity norm:              inf (no stabilizing controller found)"
         if np.isinf(res.value) else
         f"H-infinity norm ({'verified' if res.value_certified is not False else 'NOT certified, largest gain found'}):   "
         f"{_fmt(res.value)}   at {res.peak_frequency:.6g} rad/s"),
    ]
    if bound is not None:
        ratio = f"; ratio {res.value / bound:.4f}" if bound > 0 else ""  # (NN10's optimum is 0)
        lines.append(f"full-order bound:             {bound:.8g}   ({bound_note}{ratio})")
    else:
        lines.append(f"full-order bound:             {bound_note}")
    lines += [
        f"spectral abscissa:            {res.spectral_abscissa:.6g} 1/s",
        f"certificate:                  dnorm={res.certificate.get('dnorm', np.nan):.3g} "
        f"evaldist={res.certificate.get('evaldist', np.nan):.3g}",
    ]
    if np.isinf(res.value):  # (the least unstable point reached, not a design)
        lines.append("controller reached (NOT stabilizing: the lowest spectral abscissa found):")
    lines.append(str(res.controller))
    return "\n".join(lines)


def _save_plots(res, plant, bound, png: str) -> list[str]:
    from hifoojax.plotting import plot_history, plot_sigma

    import matplotlib.pyplot as plt

    written = []
    ax = plot_sigma(plant, res.controller, bound=bound, open_loop=True)
    ax.figure.savefig(png, dpi=120)
    plt.close(ax.figure)
    written.append(png)
    if res.history:
        axes = plot_history(res)
        axes[0].figure.savefig(_history_path(png), dpi=120)
        plt.close(axes[0].figure)
        written.append(_history_path(png))
    else:
        print("hifoojax: this result has no optimization history; history plot skipped", file=sys.stderr)
    return written


def _require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise BadInput("--plot needs matplotlib: pip install 'hifoojax[plot]'") from None


def cmd_solve(a) -> int:
    import hifoojax as hj

    _check_output(a.json, "--json")
    _check_output(a.plot, "--plot")
    if a.plot:
        _require_matplotlib()
    plant = _load(a.plant)
    progress = Progress(enabled=not a.quiet)
    try:
        res = hj.hifoo(plant, a.order, nrand=a.restarts, seed=a.seed, time_limit=a.time_limit,
                       **_hifoo_kwargs(progress, a.workers))
        progress.finish()
    finally:
        progress.close()
    if res.status is hj.HifooStatus.NOT_STABILIZED or np.isinf(res.value):
        print(summary(res, plant, None, "not computed (no stabilizing controller of this order)"))
        if a.json:
            _write_json(res, None, a.json)
        print(not_stabilized_message(res), file=sys.stderr)
        return EXIT_NOT_STABILIZED
    interrupted = res.status is hj.HifooStatus.INTERRUPTED
    # (after Ctrl-C the user wants the result now, not seconds of full-order synthesis)
    bound, note = (None, "not computed (interrupted)") if interrupted else full_order_bound(plant)
    print(summary(res, plant, bound, note))
    if a.json:
        _write_json(res, bound, a.json)
        print(f"wrote {a.json}")
    if a.plot:
        for path in _save_plots(res, plant, bound, a.plot):
            print(f"wrote {path}")
    if res.status is not hj.HifooStatus.SUCCESS:
        print(f"hifoojax: stopped early ({res.status.value}); the controller is the best verified one so far",
              file=sys.stderr)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def not_stabilized_message(res) -> str:
    """What to tell the user when ``solve`` returns no stabilizing controller, and what to try."""
    import hifoojax as hj

    if res.reason:  # proven: no controller of any order can do it
        return f"hifoojax: no controller can stabilize this plant: {res.reason}"
    evaluated = [s for s in res.starts if np.isfinite(s.abscissa)]
    if res.status is hj.HifooStatus.TIME_LIMIT:
        how = (f"{len(evaluated)} of {len(res.starts)} starts evaluated, best spectral abscissa "
               f"{res.spectral_abscissa:.4g} 1/s" if evaluated else "no start was evaluated: compilation took the time")
        return f"hifoojax: the time limit ended the run before any start was stabilized ({how}); try a larger --time-limit"
    return (f"hifoojax: no start could be stabilized (best spectral abscissa {res.spectral_abscissa:.4g} 1/s); "
            "try more --restarts or a higher --order")


def _write_json(res, bound, path: str) -> None:
    d = res.to_dict()
    d["full_order_bound"] = bound
    with open(path, "w") as fh:
        json.dump(d, fh, indent=1)
        fh.write("\n")


def cmd_orders(a) -> int:
    import hifoojax as hj

    plant = _load(a.plant)
    progress = Progress(enabled=not a.quiet, orders=a.orders)
    try:
        results = hj.hifoo_orders(plant, a.orders, nrand=a.restarts, seed=a.seed, time_limit=a.time_limit,
                                  **_hifoo_kwargs(progress, a.workers))
        progress.finish()
    finally:
        progress.close()
    print(f"plant {plant.name}: nx={plant.nx} nw={plant.nw} nu={plant.nu} nz={plant.nz} ny={plant.ny}")
    print("order  H-infinity norm  spectral abscissa  status          time (s)")
    for r in results:
        print(f"{r.order:5d}  {_fmt(r.value):>15s}  {r.spectral_abscissa:17.6g}  {r.status.value:14s}  "
              f"{r.timings.get('total', float('nan')):8.2f}")
    if all(not np.isfinite(r.value) for r in results):
        print("hifoojax: no order could be stabilized; try more --restarts", file=sys.stderr)
        return EXIT_NOT_STABILIZED
    return EXIT_OK


def cmd_fullorder(a) -> int:
    import hifoojax as hj
    from hifoojax.synthesis.fullorder import FullOrderError

    import warnings

    plant = _load(a.plant)
    try:
        with warnings.catch_warnings(record=True) as caught:  # printed below as notes, not as raw warnings
            warnings.simplefilter("always", hj.HifooWarning)
            r = hj.full_order_hinf(plant)
    except FullOrderError as exc:
        print(f"hifoojax: {_one_line(exc)}", file=sys.stderr)
        return EXIT_NOT_STABILIZED
    print(f"plant {plant.name}: nx={plant.nx} nw={plant.nw} nu={plant.nu} nz={plant.nz} ny={plant.ny}")
    if r.gamma_is_optimum:
        print(f"full-order optimum gamma:   {r.gamma:.8g}   ({r.method}, {r.time:.2f} s)")
    else:
        print(f"full-order optimum gamma:   not determined, at most {r.gamma:.8g}   ({r.method}, {r.time:.2f} s)")
    print(f"achieved by the controller: {r.achieved:.8g}")
    if np.isfinite(r.lower_bound) and r.lower_bound > 0:
        print(f"lower bound ({r.method}):      {r.lower_bound:.8g}")
    note = r.info.get("lower_bound_note")
    if note:
        print(f"  ({note})")
    if "singular_limit" in r.info:
        print("  the optimum is an infimum: controllers approach it with gains that grow without bound")
    for w in caught:
        if issubclass(w.category, hj.HifooWarning):
            print(f"note: {_one_line(w.message)}")
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return EXIT_OK


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    return " ".join(str(msg).split()) or type(exc).__name__


_COMMANDS = {"list": cmd_list, "solve": cmd_solve, "orders": cmd_orders, "fullorder": cmd_fullorder}


def main(argv=None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2): return instead of exiting
        return int(exc.code or 0)
    from hifoojax.errors import HifooError

    try:
        return _COMMANDS[a.cmd](a)
    except BrokenPipeError:
        # the reader closed the pipe (`hifoojax list | head`): what it read is all it wanted
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # (so the interpreter's final flush does not fail again)
        return EXIT_OK
    except BadInput as exc:
        print(f"hifoojax: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (HifooError, ValueError, KeyError, OSError) as exc:
        print(f"hifoojax: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("hifoojax: interrupted before any stabilizing controller was found", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
