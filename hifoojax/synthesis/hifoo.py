"""``hifoo``: two-stage fixed-order H-infinity synthesis from a batch of random starts.

Stage 1 (stabilization) minimizes the closed-loop spectral abscissa from every
start in one batched call, stopping each start as soon as it is below
``-stability_margin``.  Stage 2 (performance) minimizes the closed-loop
H-infinity norm (counting abscissas above ``-stage2_margin`` as unstable, 0 by
default) from every stabilized start in one batched call (BFGS, then
gradient sampling), then polishes the best point with a fresh BFGS run (as
HIFOO's second HANSO call), again from its result while a round still lowers
the value (options ``polish_rounds``, ``polish_round_rtol``).  The winner is verified independently (NumPy
eigenvalues and a NumPy frequency sweep around the certified peak) before it
is returned.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import threading
import time
import warnings
from typing import Any, Callable, Sequence

import jax
import numpy as np

from .. import _memory_maps
from .._compiled import blocked_seconds
from ..data import resolve_plant
from ..errors import HifooWarning, InvalidControllerError
from ..nonsmooth import Interrupted
from ..nonsmooth import Status as OptStatus
from ..nonsmooth import minimize
from ..nonsmooth.minimize import precompile, select_lanes
from ..objectives.hinf import precompile_hinf_info
from ..systems.closed_loop import check_compatible, check_well_posed
from ..systems.controller import Controller, Parameterization, Structure, _check_order
from ..systems.plant import Plant
from .objectives import make_abscissa_objective, make_hinf_objective, norm_scale, variable_scale
from .verification import VERIFY_RTOL, _exceeds, _schur_response, verified_abscissa, verify

#: Defaults of the ``options`` dict of :func:`hifoo` (HIFOO's values where it has one).
DEFAULT_OPTIONS: dict[str, Any] = {
    "stability_margin": 1e-6,  # stage 1 stops a start once max Re eig(Acl) < -margin (HIFOO: 0)
    # Stage 2 and the polish count a loop with max Re eig(Acl) >= -stage2_margin as unstable (+inf; 0:
    # HIFOO).  BDT2 order 0 at seed 1 with 0 drove a resonance to Re p = -1.5e-8 at 49.87 rad/s, its
    # peak kept level with the norm by a vanishing residue, where every gain is ill-conditioned: an
    # uncertified 0.656340 (right, AB13DD and mp agree); with 1e-6 a certified 0.656382 on the margin,
    # but 42k evaluations against 25k (sampling against the wall).  Not the default: the barrier turns
    # trial points away that the unconstrained path passes through, and AC10 order 1 then ends at
    # 12.2078 instead of 10.1416 (bench/results/bdt2_margin_6508917.txt).
    "stage2_margin": 0.0,
    "normtol": 1e-3,  # HIFOO's certificate tolerance (both stages)
    "evaldist": 1e-3,
    "maxit": 1000,  # BFGS iterations per start and stage
    "gradient_sampling": True,
    "gs_maxit": 100,
    # A gradient-sampling radius ends once its last gs_stall iterations (0: never, as HANSO) together
    # lowered the value by at most gs_stall_rtol |f| (see minimize).  The table at a94ec8e gave the same
    # values to 6 digits in all 8 rows with 10 as with 0, in 474 s of run against 549 s (AC10 order 1:
    # 73.8 s against 107.0 s; its polish sampled 300 iterations for a 5e-10 relative gain);
    # bench/results/table1_a94ec8e*.txt.  The ENNS chain: bench/results/enns_a94ec8e*.txt.
    "gs_stall": 10,
    "gs_stall_rtol": 1e-10,
    # Stage 2's gradient sampling from "all" uncertified BFGS end points, or only the "best" one
    # (HANSO).  "all" finds better minima: ENNS order 4 (from order 3) 1.166883 against 1.191949
    # (published 1.1923); it costs time: BDT2 order 0 1182 s of stage 2 against 604 s.
    "gs_start": "all",
    # ... but of those only the starts whose BFGS end value is within this share of the best one (inf:
    # all; see minimize's gs_within).  Every winner seen came from within 0.74 % of the best BFGS end
    # (ENNS orders 3-5 from the order below: 0.74, 0.27, 0 %; BDT2 and AC10 order 1: 0 %), and sampling
    # improved a start by at most 2.6 %; sampling from the others cost most of the evaluations: BDT2
    # 16880 instead of 27362 (same 0.649525), AC10 order 1 a start at +800 % took 44805 of 67344.
    "gs_within": 0.05,
    # Stage 2's BFGS: after race_after iterations (0: never) only the starts whose value is within
    # race_within of the best one go on; the others stop (status RACE_LOST).  The iterates of those
    # that go on are unchanged.  Off by default: in the histories of bench/results/race_sim_d088f0e.txt
    # a race after 200 iterations at 5 % keeps the winners of BDT2 and AC10 (both orders) and would save
    # 27-65 % of their evaluations, but it drops the winners of ENNS orders 6 and 7 (from the order
    # below), which were 11.6 % and 5.0 % behind at iteration 200 (19 % at 100).
    "race_after": 0,
    "race_within": 0.05,
    # The polish's gradient sampling: from the better of its two lanes only ("best") or from both.
    # CM4 order 0: "best" 0.816502 with a 25 s polish; "all" 0.816497 but still sampling after
    # 1500 s; BDT2 0.639236 (polish 6 s) against 0.637874 (polish 244 s).
    "polish_gs_start": "best",
    "polish": True,  # fresh BFGS + GS from the best point (HIFOO's second hanso call)
    # Stage 1's gradient sampling from the starts BFGS left unstable even when another start is stable
    # (True), or only when none is (False: HIFOO).  AC10 order 0: stage 1 26.1 s -> 7.5 s with False
    # (two N(0, 1) starts at abscissa 682 spent 11.5k evaluations each in sampling, never stable), order
    # 1: 60 s -> 12 s; the same values on AC8, HE1, REA2, HF1, AC10 (both orders) and BDT2 either way.
    "stage1_gs_if_stable": False,
    # A stage-2 line-search trial whose first candidate peak already exceeds the level the trial must
    # beat is rejected without the level test (hinf_info's bound; more than 16 closed-loop states).
    # The iterates are the same (a rejected trial's value is never used); only the cost changes.
    "bounded_trials": True,
    # ... and gradient sampling's sample points skip the level test too (a bound of -1e300: the seed
    # peak's gain and its gradient; only the samples' gradients enter the bundle, the line search from
    # the bundle's direction uses certified values; more than 16 closed-loop states).  A BDT2 sample costs
    # 5.8 ms instead of 16.6, but the rows gain little: at 979a71b, alone, AC10 order 0 51.0 s against
    # 53.3 s, order 1 77.1 s (15837 evaluations, same 10.141578) against 72.2 s (14458), HF1 14.3 against
    # 16.4 s, CM4 54.3 against 61.9 s (bench/results/ab_bounded_samples_979a71b.txt); BDT2 the same
    # 0.647637 with 17380 evaluations (374 s beside other work).  Off by default: it changes paths for
    # a gain within the noise (4 % in all).
    "bounded_samples": False,
    # ... and a second polishing run beside it in coordinates relative to that point (point_scale)
    "polish_point_scale": True,
    # ... and this many more in the plant's gain coordinates (variable_scale): from the best point itself
    # (unless those are its start's coordinates already), then from copies perturbed by N(0, 1)
    # directions of relative sizes polish_perturbation_size, x sqrt(10) each next one (a basin hop).
    # BDT2 order 0 at 7100f8e, as hifoo(init=K, nrand=4) from the result K: seed 0 0.652196 -> 0.643092
    # (from the smallest of HIFOO's perturbations, 1e-3; the larger ones fell to 1.6-4.3), seed 1
    # 0.660149 -> 0.647847 (from K itself in gain coordinates); bench/results/row_BDT2_0_*7100f8e.txt.
    # As this option (2: K itself in gain coordinates and one perturbation of 1e-3, other directions):
    # seed 1 0.660149 -> 0.649005, seed 0 unchanged at 0.652196 (bench/results/row_BDT2_0_restarts2_*).
    # (The perturbed lanes rarely help there: that K's loop is unstable at 6 of 6 directions of 1e-3 and
    # 4 of 6 of 1e-4; its winner was the lane from K itself.)
    "polish_restarts": 2,
    "polish_perturbation_size": 1e-3,
    # The polish repeats from its result (a fresh BFGS: its inverse Hessian reset) while a round lowers the
    # value by more than polish_round_rtol (relative), at most polish_rounds times (1: one polish, as before;
    # 0: none, as polish False).  BDT2 order 0 at seed 0: the polish's point-scaled lane ended at BFGS's
    # maxit still descending (0.653235 -> 0.652196); a second round from there reached 0.649228 (6316
    # evaluations), the whole row 0.647637 (seed 1: 0.649005 -> 0.647980; bench/results/*rounds*1fef003*).
    "polish_rounds": 4,
    "polish_round_rtol": 1e-4,
    "scaled_fraction": 0.5,  # share of random starts drawn in plant-scaled coordinates
    "scaled_start_size": 0.1,  # std of scaled starts (in scaled units); a pair (lo, hi): log-spaced
    # The coordinate systems the scaled starts take in turn: "norms" (norm_scale, from the norms of B2
    # and C2) and "gains" (variable_scale, from the measurement transfer G22).  Neither wins everywhere:
    # AC10 order 1 reaches 10.1416 from 4 of 5 gain-scaled starts and 13.1 without them; AC8 needs 2.5
    # times the evaluations in gain-scaled coordinates, whose channel gains are 1000 times off there;
    # ENNS order 5 (from order 4, two fresh scaled starts) 1.130149 with a norm-scaled first, 1.154642
    # with a gain-scaled first; BDT2's gain-scaled starts stop at 1.6-2.1.
    "scaled_coordinates": ("norms", "gains"),
    # The coordinates each start is optimized in (BFGS's H0 = I, the gradient-sampling box, normtol):
    # scaled and init starts always use the plant-scaled ones (variable_scale; AC10 needs them).
    # False: the N(0, 1) starts use the controller's own entries, as HIFOO (BDT2 order 0 reaches
    # 0.655 that way and 0.79 in scaled coordinates); True: plant-scaled as well.
    "randn_in_plant_scale": False,
    # With ``init``: share of the ``nrand`` starts drawn fresh (randn/scaled as without init) instead of
    # as perturbations of init.  0 is HIFOO (init + nrand perturbations); hifoo_orders uses 0.5.
    "fresh_fraction": 0.0,
    # Starts run one after the other inside one compiled program (1) or vmapped (None).
    # Measured on AC8 order 0, 10 starts, stage 2: 2.4 s with 1 against 38 s vmapped: on CPU
    # a batched H-infinity evaluation costs as much per lane as a single one, and vmapped
    # lanes wait for the slowest line search at every iteration.  GS samples stay vmapped.
    "lane_batch": 1,
    # Threads that run groups of those starts at the same time, one group per core (None: the usable
    # cores).  The iterates do not depend on it.  AC8 order 0 stage 2 (8 starts): 3.01 s with 1, 1.57 s
    # with 2 on this 2-core machine.
    "workers": None,
    # Compile stage 2 and the final verification on a second thread while stage 1 runs.
    # Cold-cache effect measured by bench/compile_overlap.py (REA2 order 0: 18.1 -> 13.7 s).
    "background_compile": True,
    # With a time limit too short for the final verification itself (wide plants above ~400 states,
    # where one closed-loop norm costs tens of seconds), False returns the verified-stable controller
    # without its norm (value NaN, a HifooWarning) to honour the limit; True verifies past the limit.
    "verify_over_limit": False,
}


_NO_LIMIT = 1e7  # seconds: "no time limit", still chunked

#: Background compile steps (step name and problem shapes) that a call without a time limit ended
#: before reaching: later calls do not compile them ahead (see ``hifoo``'s compile_ahead).
_NOT_NEEDED_AHEAD: set = set()


class HifooStatus(enum.Enum):
    """Outcome of :func:`hifoo`."""

    SUCCESS = "success"  # a stabilizing controller, optimized and verified
    NOT_STABILIZED = "not_stabilized"  # no start could be stabilized; see spectral_abscissa
    TIME_LIMIT = "time_limit"  # stopped by time_limit; the best verified controller so far
    INTERRUPTED = "interrupted"  # KeyboardInterrupt; the best verified controller so far


@dataclasses.dataclass
class StartRecord:
    """One row of the per-start table."""

    kind: str  # "randn", "scaled" (gain-scaled), "norm-scaled", "init" or "init+perturbation"
    abscissa: float  # closed-loop spectral abscissa after stage 1
    value: float  # H-infinity norm after stage 2 (inf if not stabilized)
    iterations: int
    evaluations: int
    status: str


@dataclasses.dataclass
class HifooResult:
    """Result of :func:`hifoo` (see the attributes' comments for units and meaning)."""

    controller: Controller  # the best controller (lowest-abscissa one if NOT_STABILIZED)
    value: float  # verified closed-loop H-infinity norm (inf if not stabilized)
    spectral_abscissa: float  # max Re eig of the closed loop, 1/s
    status: HifooStatus
    certificate: dict  # {"dnorm", "evaldist"} of the nonsmooth optimizer at the winner
    starts: list  # list[StartRecord]
    # seconds: "stage1", "stage2", "polish", "verify", "total"; "compile" + "run" = "total", where "compile" is
    # the time the calling threads spent compiling (or loading from the persistent cache) or waiting for a
    # program; a compilation on the background thread during stage 1 is not counted (it slows the run).
    timings: dict
    order: int
    plant_name: str | None = None
    peak_frequency: float = float("nan")  # rad/s
    # {"stage1": [...], "stage2": [...]}: one dict per start that ran in the stage, with "start" (row of
    # `starts`), "kind", "evaluations" (cumulative count after each iteration) and "f" (objective there).
    # The winner's stage-2 entry goes on through the polish rounds (so it ends at `value`'s point), while
    # its row of `starts` stops at the end of stage 2.
    history: dict | None = None
    # True when the final verification's level-set test proved ``value`` to 1e-10 relative and its
    # frequency sweep found no larger gain; False means ``value`` is the largest gain found (a lower
    # bound that may be low), and hifoo warns (HifooWarning).  None: not stabilized, or an old record.
    value_certified: bool | None = None
    # Why nothing was stabilized, when a test on the plant proves it (no controller of any order and
    # structure stabilizes it: an unstable mode uncontrollable from u or unobservable from y); else None.
    reason: str | None = None
    # The hj.Plant the controller was designed for (not serialized: a result read from JSON has None).
    plant: Plant | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def time(self) -> float:
        """Wall time of the call in seconds (``timings["total"]``)."""
        return float(self.timings.get("total", float("nan")))

    def plot_sigma(self, plant=None, **kwargs):
        """Closed-loop singular values against frequency (see :func:`hifoojax.plotting.plot_sigma`).

        ``plant`` defaults to the plant this result was computed for; a result read from JSON knows only
        its plant's name, which is looked up among the bundled plants, and that plant is used only if its
        closed loop has this result's value (a plant of the user's that shares a bundled name does not).
        """
        from ..plotting import plot_sigma

        if plant is None:
            plant = self.plant if self.plant is not None else self._bundled_plant()
        return plot_sigma(resolve_plant(plant), self.controller, **kwargs)

    def _bundled_plant(self) -> Plant:
        """The bundled plant of this result's name, if its closed loop with the controller has ``value``."""
        from ..data import compleib_names

        bundled = {n.upper() for n in compleib_names()} | {"ENNS"}
        if self.plant_name is None or self.plant_name.upper() not in bundled:
            raise ValueError(f"plant {self.plant_name!r} is not a bundled plant: pass plant= (the hj.Plant it was "
                             "designed for)")
        plant = resolve_plant(self.plant_name)
        K = self.controller
        fits = (K.Dk.shape == (plant.nu, plant.ny))
        if fits and np.isfinite(self.value):
            value = verify(plant, K)[0]
            fits = bool(np.isfinite(value) and abs(value - self.value) <= 1e-6 * self.value)
        if not fits:
            raise ValueError(f"this result's plant is not the bundled {self.plant_name} (its closed loop with the "
                             f"controller does not have the value {self.value:.10g}): pass plant= (the hj.Plant it "
                             "was designed for)")
        return plant

    def plot_history(self, **kwargs):
        """Best value against evaluations per start (see :func:`hifoojax.plotting.plot_history`)."""
        from ..plotting import plot_history

        if not self.history:
            raise ValueError("this result has no history")
        return plot_history(self, **kwargs)  # a result: the figure is titled with plant, order and value

    def __repr__(self) -> str:
        return (
            f"HifooResult(plant={self.plant_name!r}, order={self.order}, status={self.status.value}, "
            f"value={self.value:.6g}{'' if self.value_certified is not False else ' (not certified)'}, spectral_abscissa={self.spectral_abscissa:.4g}, "
            f"starts={len(self.starts)}, time={self.timings.get('total', float('nan')):.2f}s"
            + (f", reason={self.reason!r}" if self.reason else "") + ")"
        )

    def to_dict(self) -> dict:
        """A JSON-serializable dict (controller matrices as nested lists)."""
        return {
            "plant": self.plant_name,
            "order": self.order,
            "status": self.status.value,
            "value": _num(self.value),
            "spectral_abscissa": _num(self.spectral_abscissa),
            "peak_frequency": _num(self.peak_frequency),
            "value_certified": self.value_certified,
            "certificate": {k: _num(v) for k, v in self.certificate.items()},
            "controller": {k: np.asarray(v).tolist() for k, v in self.controller.arrays().items()},
            "starts": [{k: _num(v) for k, v in dataclasses.asdict(s).items()} for s in self.starts],
            "timings": {k: _num(v) for k, v in self.timings.items()},
            "history": _jsonable(self.history),
            "reason": self.reason,
        }

    def to_json(self, path=None, **kwargs) -> str:
        """The result as JSON text (``kwargs`` go to ``json.dumps``, e.g. ``indent=2``), also written to the file
        ``path`` when given.  :meth:`from_json` reads either back."""
        text = json.dumps(self.to_dict(), **kwargs)
        if path is not None:
            with open(path, "w") as f:
                f.write(text)
        return text

    @classmethod
    def from_dict(cls, d: dict) -> "HifooResult":
        c = d["controller"]
        nu, ny = np.asarray(c["Dk"], float).shape
        nk = d["order"]
        K = Controller(
            np.asarray(c["Ak"], float).reshape(nk, nk),
            np.asarray(c["Bk"], float).reshape(nk, ny),
            np.asarray(c["Ck"], float).reshape(nu, nk),
            np.asarray(c["Dk"], float).reshape(nu, ny),
        )
        return cls(
            controller=K, value=float(d["value"]), spectral_abscissa=float(d["spectral_abscissa"]),
            status=HifooStatus(d["status"]), certificate={k: float(v) for k, v in d["certificate"].items()},
            starts=[_start_record(s) for s in d["starts"]], timings=_from_jsonable(dict(d["timings"])), order=nk,
            plant_name=d.get("plant"), peak_frequency=float(d.get("peak_frequency", "nan")),
            history=_from_jsonable(d.get("history")), value_certified=d.get("value_certified"),
            reason=d.get("reason"),
        )

    @classmethod
    def from_json(cls, source) -> "HifooResult":
        """A result from JSON text, or from a JSON file's path (``str`` or ``os.PathLike``; the output of
        :meth:`to_json` or of ``hifoojax solve --json``).  Its ``plant`` is None: pass ``plant=`` to
        :meth:`plot_sigma` unless the plant is a bundled one."""
        if isinstance(source, bytes):
            source = source.decode()
        if not isinstance(source, str) or not source.lstrip().startswith("{"):
            with open(os.fspath(source)) as f:
                source = f.read()
        return cls.from_dict(json.loads(source))


def _num(v):
    """A JSON scalar: non-finite floats as the strings ``"nan"``, ``"inf"``, ``"-inf"`` (strict JSON has no
    NaN or Infinity), NumPy scalars as Python ones."""
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if np.isfinite(v) else str(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def _jsonable(v):
    """:func:`_num` on every scalar of nested dicts and lists."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return _num(v)


_NON_FINITE = {"nan": float("nan"), "inf": float("inf"), "-inf": float("-inf")}


def _from_jsonable(v):
    """The inverse of :func:`_jsonable` for numbers: ``"nan"``, ``"inf"`` and ``"-inf"`` back to floats."""
    if isinstance(v, dict):
        return {k: _from_jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_from_jsonable(x) for x in v]
    if isinstance(v, str) and v in _NON_FINITE:
        return _NON_FINITE[v]
    return v


def _start_record(d: dict) -> StartRecord:
    """A :class:`StartRecord` from its :meth:`HifooResult.to_dict` row (numbers restored to their types)."""
    return StartRecord(kind=d["kind"], abscissa=float(d["abscissa"]), value=float(d["value"]),
                       iterations=int(d["iterations"]), evaluations=int(d["evaluations"]), status=d["status"])


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _check_hifoo_options(o: dict) -> None:
    """Validate the options that :func:`hifoo` itself uses (the optimizer checks the rest)."""
    from ..nonsmooth.minimize import _check_options, _OPTION_DEFAULTS

    _check_options({**_OPTION_DEFAULTS, **{k: o[k] for k in ("normtol", "evaldist", "maxit", "gs_maxit", "workers",
                                                             "gs_within", "race_after", "race_within",
                                                             "gs_stall", "gs_stall_rtol")}})
    for name in ("stability_margin", "stage2_margin"):
        margin = o[name]
        if not (isinstance(margin, (int, float, np.floating)) and 0 <= float(margin) < math.inf):
            raise ValueError(f"option {name} must be a finite number >= 0, got {margin!r}")
    if not (isinstance(o["scaled_fraction"], (int, float, np.floating)) and 0 <= o["scaled_fraction"] <= 1):
        raise ValueError(f"option scaled_fraction must be in [0, 1], got {o['scaled_fraction']!r}")
    if not (isinstance(o["fresh_fraction"], (int, float, np.floating)) and 0 <= o["fresh_fraction"] <= 1):
        raise ValueError(f"option fresh_fraction must be in [0, 1], got {o['fresh_fraction']!r}")
    size = o["scaled_start_size"]
    pair = isinstance(size, (tuple, list))
    sizes = list(size) if pair else [size]
    positive = all(isinstance(v, (int, float, np.floating)) and 0 < v < math.inf for v in sizes)
    if not (positive and (not pair or (len(sizes) == 2 and sizes[0] <= sizes[1]))):
        raise ValueError("option scaled_start_size must be a positive number or a pair (lo, hi) with "
                         f"0 < lo <= hi, got {size!r}")
    if o["lane_batch"] not in (None, 1):
        raise ValueError(f"option lane_batch must be None (vmap) or 1 (one start after the other), got {o['lane_batch']!r}")
    coords = o["scaled_coordinates"]
    if not (isinstance(coords, (tuple, list)) and len(coords) > 0 and all(c in _COORDINATES for c in coords)):
        raise ValueError("option scaled_coordinates must be a non-empty sequence of "
                         f"{sorted(_COORDINATES)}, got {coords!r}")
    for name in ("randn_in_plant_scale", "verify_over_limit", "background_compile", "polish_point_scale",
                 "bounded_trials", "bounded_samples", "stage1_gs_if_stable", "polish", "gradient_sampling"):
        if not isinstance(o[name], (bool, np.bool_)):
            raise ValueError(f"option {name} must be True or False, got {o[name]!r}")
    count = o["polish_restarts"]
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ValueError(f"option polish_restarts must be an integer >= 0, got {count!r}")
    rounds = o["polish_rounds"]
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 0:
        raise ValueError(f"option polish_rounds must be an integer >= 0, got {rounds!r}")
    rtol = o["polish_round_rtol"]
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float, np.floating)) or not 0 <= rtol < 1:
        raise ValueError(f"option polish_round_rtol must be a number in [0, 1), got {rtol!r}")
    size = o["polish_perturbation_size"]
    if not (isinstance(size, (int, float, np.floating)) and 0 < size < math.inf):
        raise ValueError(f"option polish_perturbation_size must be a positive number, got {size!r}")
    for name in ("gs_start", "polish_gs_start"):
        if o[name] not in ("all", "best"):
            raise ValueError(f"option {name} must be 'all' or 'best', got {o[name]!r}")


def _init_vector(init, par: Parameterization, plant: Plant) -> np.ndarray:
    if not isinstance(init, Controller):
        raise InvalidControllerError(f"init must be an hj.Controller, got {type(init).__name__}")
    if (init.nu, init.ny) != (plant.nu, plant.ny):
        raise InvalidControllerError(
            f"init: Dk has shape {(init.nu, init.ny)}, expected {(plant.nu, plant.ny)} (controls x measurements)"
        )
    padded_from = None
    if init.order != par.order:
        if init.order > par.order:
            raise InvalidControllerError(f"init has order {init.order} > requested order {par.order}")
        padded_from, init = init.order, init.padded(par.order)
    try:
        return par.to_vector(init)
    except InvalidControllerError as exc:
        if padded_from is None:
            raise
        raise InvalidControllerError(
            f"init of order {padded_from}, padded to order {par.order} as HIFOO pads (zero new rows of Bk and "
            f"columns of Ck, -1 on the new diagonal of Ak), does not respect the structure: {exc}") from None


def _scaled_sizes(size, count: int) -> np.ndarray:
    """Standard deviations of the ``count`` scaled starts: one number for all, or ``(lo, hi)`` log-spaced."""
    if np.ndim(size) == 0:
        return np.full(count, float(size))
    lo, hi = (float(v) for v in size)
    return np.geomspace(lo, hi, count) if count > 1 else np.array([np.sqrt(lo * hi)])


#: Start kinds of the scaled starts, by coordinate system (option ``scaled_coordinates``).
_COORDINATES = {"gains": "scaled", "norms": "norm-scaled"}


def _starting_points(key, nrand: int, par: Parameterization, scales: dict, x_init, opts):
    """``(X0 (B, nvar), kinds, S0 (B, nvar))``: controller entries and each start's coordinates.

    ``scales`` maps ``"gains"`` and ``"norms"`` to plant-scaled coordinates
    (:func:`variable_scale`, :func:`norm_scale`).  The scaled starts are
    ``N(0, s^2)`` in the coordinate systems of ``scaled_coordinates`` in turn,
    init and its perturbations are drawn in ``"gains"``, the ``randn`` starts are
    HIFOO's N(0, 1) entries (their own coordinates are the entries themselves
    unless ``randn_in_plant_scale``).  Without init: ``nrand`` fresh starts.
    With init: init itself, then ``nrand - n_fresh`` perturbed copies (HIFOO's
    log-spaced sizes) and ``n_fresh = round(fresh_fraction * nrand)`` fresh starts.
    """
    scale = scales["gains"]
    own = np.ones_like(scale) if not opts["randn_in_plant_scale"] else scale
    coords = list(opts["scaled_coordinates"])
    kinds: list[str] = []
    rows = []
    k1, k2 = jax.random.split(key)
    n_fresh = nrand
    if x_init is not None:
        n_fresh = int(round(opts["fresh_fraction"] * nrand))
        n_pert = nrand - n_fresh
        z0 = x_init / scale
        rows.append(z0)
        kinds.append("init")
        xi = np.asarray(jax.random.normal(k1, (max(n_pert, 1), par.nvar)))
        nz = np.linalg.norm(z0)
        sig = [0.1 * nz] if n_pert == 1 else [nz * 10 ** (-3 + 2 * k / (n_pert - 1)) for k in range(n_pert)]
        for k in range(n_pert):
            rows.append(z0 + sig[k] * xi[k])
            kinds.append("init+perturbation")
    n_scaled = int(round(opts["scaled_fraction"] * n_fresh))
    n_randn = n_fresh - n_scaled
    g = np.asarray(jax.random.normal(k2, (max(n_fresh, 1), par.nvar)))
    X = [z * scale for z in rows]
    S = [scale] * len(rows)
    for i in range(n_randn):  # HIFOO's starts: N(0, 1) entries of the controller itself
        X.append(g[i])
        S.append(own)
        kinds.append("randn")
    sizes = _scaled_sizes(opts["scaled_start_size"], n_scaled)
    for k, i in enumerate(range(n_randn, n_fresh)):  # N(0, s^2) in plant-scaled coordinates
        c = coords[k % len(coords)]
        X.append(sizes[k] * g[i] * scales[c])
        S.append(scales[c])
        kinds.append(_COORDINATES[c])
    return np.stack(X), kinds, np.stack(S)


def _restart_points(key, x, scale, count: int, size: float, same_coordinates: bool = False):
    """``(count, nvar)`` restart points for lanes in the coordinates ``scale``: ``x`` itself (unless
    ``same_coordinates``: a lane from ``x`` in those runs already), then copies of ``x`` moved by ``N(0, 1)``
    directions ``xi_k`` in those coordinates, of norms ``size ||x / scale|| ||xi_k||`` times ``1, sqrt(10), 10, ...``
    (perturbed as :func:`_starting_points` perturbs ``init``, with smaller sizes: the polish stays near ``x``)."""
    z = x / scale
    n_pert = count if same_coordinates else count - 1
    xi = np.asarray(jax.random.normal(key, (max(n_pert, 1), x.shape[0])))[:n_pert]
    sizes = size * np.linalg.norm(z) * 10.0 ** (0.5 * np.arange(n_pert))
    moved = (z[None] + sizes[:, None] * xi) * scale[None]
    return moved if same_coordinates else np.concatenate([x[None], moved])


# ---------------------------------------------------------------------------
# the verification's share of a time limit (verify itself: verification.py)
# ---------------------------------------------------------------------------


# The level set of the final verification costs about one stage-2 evaluation (a tighter tolerance,
# no gradient); stage 2 stops early enough to leave this many evaluations, and the time of the
# verification's frequency sweep (_verify_sweep_seconds).
_VERIFY_EVALUATIONS = 1.5
# hifoo skips the norm when the whole verification (sweep and level set, estimated from the sizes)
# would end this far past the limit.
_VERIFY_GRACE = 5.0  # seconds


def _response_seconds(n: int, m: int, p: int) -> tuple[float, float]:
    """``(form, svd)``: seconds to form one frequency response of an n-state, m-input, p-output loop
    in a Schur basis (with its cheap norm bounds), and for one full SVD of it; timed on random data
    of these sizes (best of 3)."""
    rng = np.random.default_rng(0)
    Tschur = np.triu(rng.standard_normal((n, n))) - 2 * n * np.eye(n)
    Bz, Cz, D = (rng.standard_normal(shape) + 0j for shape in ((n, m), (p, n), (p, m)))
    eye = np.eye(n)
    form = svd = math.inf
    for _ in range(3):
        t = time.perf_counter()
        G = _schur_response(Tschur, Bz, Cz, D, 1.0, eye)
        _exceeds(G, math.inf)
        t1 = time.perf_counter()
        np.linalg.norm(G, 2)
        form, svd = min(form, t1 - t), min(svd, time.perf_counter() - t1)
    return form, svd


def _sweep_frequencies(n: int) -> int:
    """Frequencies of verify's sweep at most: 200 grid points, 41 around the peak, 0, and ``n`` pole frequencies
    (HF2D5_M289 has 433 in all); the level set's screening evaluates about as many."""
    return 242 + n


def _verify_sweep_seconds(n: int, m: int, p: int) -> float:
    """Estimated wall time of verify's frequency sweep for a closed loop with n states, m inputs, p outputs.

    One response per sweep frequency (:func:`_sweep_frequencies`) plus a full SVD at
    a tenth of them.  Forming costs ``O(n^2 m)`` per frequency: on the wide 256- to
    576-state plants (``m, p ~ n``) the sweep takes ten seconds or more, which a
    time-limited stage 2 must leave free.
    """
    form, svd = _response_seconds(n, m, p)
    return (form + 0.1 * svd) * _sweep_frequencies(n)


#: Seconds per (2n)^3 of one Hamiltonian eigenvalue problem (LAPACK geev, values only): 0.19 s at n = 256 here.
_EIG_SECONDS_PER_CUBE = 1.4e-9
#: Hamiltonian eigenvalue problems and polished frequencies (4 peaks x 22) the verification's level set is allowed for.
_VERIFY_HAMILTONIANS, _VERIFY_POLISH_FREQUENCIES = 2, 88


def _verify_level_set_seconds(n: int, m: int, p: int) -> float:
    """Estimated wall time of the verification's level set (:func:`hinf_info` at ``VERIFY_RTOL``).

    Its screening forms the response at about as many frequencies as the sweep
    and its polish at ~88 more, each with an SVD when ``min(m, p) > 2``; then a
    couple of Hamiltonian eigenvalue problems of size ``2n``.  COMPleib TL (256
    states, 256 inputs and outputs): 7 s measured, one evaluation of stage 2
    costs as much, so a time-limited run cannot learn it from stage 2 in time
    (it ended 19 s past a 30 s limit).
    """
    form, svd = _response_seconds(n, m, p)
    per_frequency = form + (svd if min(m, p) > 2 else 0.0)
    return (per_frequency * (_sweep_frequencies(n) + _VERIFY_POLISH_FREQUENCIES)
            + _VERIFY_HAMILTONIANS * _EIG_SECONDS_PER_CUBE * (2 * n) ** 3)


def _or_points_reached(run: Callable):
    """``(run(), False)``, or ``(result, True)`` with the points a :func:`minimize` inside had reached when
    Ctrl-C stopped it (:class:`~hifoojax.nonsmooth.Interrupted`; re-raised if it had none)."""
    try:
        return run(), False
    except Interrupted as e:
        if e.result is None:
            raise
        return e.result, True


def _minimize_objective(objective, Z: np.ndarray, S: np.ndarray, **kwargs):
    """:func:`minimize` of an :class:`~.objectives.Objective` from ``Z (k, n)`` in coordinate scales ``S (k, n)``.

    With ``lane_batch=1`` every program runs one start per call, so stage 2
    (any number of stabilized starts) and the polish share one compiled program.
    """
    return minimize(objective.fun, Z, args=objective.args, scale=S, **kwargs)


def point_scale(x: np.ndarray, scale: np.ndarray, floor: float = 1e-3) -> np.ndarray:
    """Coordinates relative to the point ``x (n,)``: ``max(|x_i|, floor * scale_i)``.

    A unit step then changes every entry by about its own size.  Measured on
    AC10 order 1 from a controller at 11.125 (300 s budget): 10.535 in these
    coordinates, 10.751 in the plant-scaled ones the start had used.
    """
    return np.maximum(np.abs(x), floor * scale)


def _history_entries(r, rows, kinds) -> list[dict]:
    """Per-start history of one :func:`minimize` call (see :attr:`HifooResult.history`).

    The BFGS iterations are recorded one by one; when gradient sampling ran
    after them, its end point is appended with the final evaluation count.
    """
    out = []
    for i, j in enumerate(rows):
        keep = np.isfinite(r.history[i])
        f = [float(v) for v in r.history[i][keep]]
        ev = [int(v) for v in r.history_evaluations[i][keep]]
        if not ev or int(r.evaluations[i]) > ev[-1]:
            f.append(float(r.f[i]))
            ev.append(int(r.evaluations[i]))
        out.append({"start": int(j), "kind": kinds[int(j)], "evaluations": ev, "f": f})
    return out


def _append_polish(entries: list[dict], row: int, r) -> None:
    """Continue the winner's stage-2 history with the polishing run ``r`` (one start)."""
    for e in entries:
        if e["start"] == row:
            base = e["evaluations"][-1] if e["evaluations"] else 0
            (extra,) = _history_entries(r, [row], {row: e["kind"]})
            e["evaluations"] += [base + v for v in extra["evaluations"]]
            e["f"] += extra["f"]


# ---------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------


def hifoo(plant, order: int = 0, *, nrand: int = 10, seed: int = 0, init: Controller | None = None,
          structure: Structure | None = None, time_limit: float | None = None,
          options: dict | None = None, progress=None) -> HifooResult:
    """Fixed-order H-infinity controller design (two stages, batched random restarts).

    Args:
        plant: an :class:`hj.Plant`, a bundled plant name ("AC8", "ENNS", ...),
            a ``.npz``/``.mat`` path, or ``(StateSpace, nmeas, ncon)``.
        order: controller order ``nk >= 0`` (0 = static output feedback).
        nrand: number of random starts (``> 0``); half are HIFOO's N(0, 1)
            starts, optimized in the controller's own entries as HIFOO does,
            half are drawn and optimized in plant-scaled coordinates, alternately
            those of :func:`~hifoojax.synthesis.objectives.variable_scale` (from the
            measurement transfer) and of :func:`~hifoojax.synthesis.objectives.norm_scale`
            (option ``scaled_coordinates``).  With ``init``
            they are ``nrand`` perturbations of it instead (as HIFOO), or a share
            ``options["fresh_fraction"]`` of them is drawn fresh.
        seed: seed of the ``jax.random`` key: same seed, same result.
        init: a controller of the same or a lower order (padded) to start from.  The result is never
            worse than it: when the final verification finds the winner worse than the optimizer saw it
            and ``init`` verifies better, ``init`` (padded) is returned.
        structure: an :class:`hj.Structure` of free and fixed entries.
        time_limit: wall-clock seconds (compilation included) for both stages
            and the final verification.  If the verification alone cannot fit
            (wide plants of hundreds of states), the stabilizing controller is
            returned with ``value`` NaN and a :class:`HifooWarning` unless
            ``options["verify_over_limit"]`` is True.  The stages leave the
            verification its estimated time, stage 1 only once a start is
            stable; a start first stable inside that reserve is returned with
            status ``TIME_LIMIT``, its norm verified if that still fits.
        options: overrides of :data:`DEFAULT_OPTIONS`.
        progress: optional ``fn(event: dict)`` called on the host every ~0.2 s
            with ``stage`` ("stage1", "stage2", "polish", "verify"), ``done``
            and ``total`` (starts finished / starts in this stage; in the polish,
            its lanes, counted anew in each round, whose number, from 1, the
            polish's events carry as ``round``; the verification reports
            0 of 1 when it begins and 1 of 1, with the verified value as
            ``best``, when it ends), ``best`` (best objective so far in this
            stage, inf if none), ``elapsed`` (seconds since the call began)
            and, except in the verification, ``phase`` ("bfgs", or "gs" when
            gradient sampling runs, on fewer starts, with ``done`` and
            ``total`` counted anew).

    Ctrl-C (KeyboardInterrupt) during the optimization returns, within about
    0.2 s plus the verification, the best stabilizing controller found so
    far (in stage 2 or the polish: the best point any start had reached),
    verified, with status ``INTERRUPTED``; if no start was stabilized yet the
    KeyboardInterrupt propagates.

    Only the closed loop is stabilized: as in HIFOO, the controller itself may be unstable (``Ak``
    not Hurwitz) when that gives a lower norm; pass a ``structure`` that fixes ``Ak`` to rule it out.

    Returns:
        :class:`HifooResult`; when nothing could be stabilized its status is
        ``NOT_STABILIZED``, ``value`` is ``inf`` and ``spectral_abscissa`` the
        best abscissa reached.  ``value`` NaN (status ``TIME_LIMIT``): the
        controller is verified stabilizing but its norm was not computed.
    """
    t_start = time.perf_counter()
    _memory_maps.relieve_pressure()
    plant = resolve_plant(plant)
    order = _check_order(order)
    if isinstance(nrand, bool) or not isinstance(nrand, (int, np.integer)) or nrand < 1:
        raise ValueError(f"nrand must be a positive integer, got {nrand!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer (the jax.random key's seed), got {seed!r}")
    if time_limit is not None:
        try:
            ok = float(time_limit) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"time_limit must be positive seconds, got {time_limit!r}")
    opts = dict(DEFAULT_OPTIONS)
    unknown = set(options or {}) - set(DEFAULT_OPTIONS)
    if unknown:
        raise TypeError(f"unknown hifoo option(s): {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}")
    opts.update(options or {})
    _check_hifoo_options(opts)
    par = Parameterization(order, plant.nu, plant.ny, structure)
    x_init = _init_vector(init, par, plant) if init is not None else None
    if x_init is not None:
        Kinit = par.to_controller(x_init)
        check_compatible(plant, Kinit)
        check_well_posed(plant, Kinit)
    plant_scale = variable_scale(plant, par)
    key = jax.random.PRNGKey(seed)
    k_starts, k_gs1, k_gs2, k_gs3 = jax.random.split(key, 4)
    scales = {"gains": plant_scale, "norms": norm_scale(plant, par)}
    X0, kinds, S0 = _starting_points(k_starts, nrand, par, scales, x_init, opts)
    deadline = None if time_limit is None else t_start + float(time_limit)

    def remaining():
        # Without a limit the optimizer still runs in ~0.2 s chunks (a distant deadline), so that
        # Ctrl-C is seen between chunks and the best controller so far can be returned.
        return _NO_LIMIT if deadline is None else max(deadline - time.perf_counter(), 1e-3)

    common = dict(normtol=opts["normtol"], evaldist=opts["evaldist"], maxit=opts["maxit"],
                  gs_maxit=opts["gs_maxit"], gs_stall=opts["gs_stall"], gs_stall_rtol=opts["gs_stall_rtol"],
                  gradient_sampling=opts["gradient_sampling"],
                  gs_start=opts["gs_start"], lane_batch=opts["lane_batch"], workers=opts["workers"], history=True)
    # stage 2's line-search trials may stop at a gain above the level they must beat (minimize's lower_bounds)
    hinf_common = {**common, "lower_bounds": bool(opts["bounded_trials"]),
                   "sample_lower_bounds": bool(opts["bounded_samples"])}
    stage2_options = {**hinf_common, "gs_within": opts["gs_within"],  # (stage 1 samples from every start)
                      "race_after": opts["race_after"], "race_within": opts["race_within"]}
    # (the BFGS programs are shared; the polish's two lanes start from one point and are not raced)
    polish_options = {**stage2_options, "gs_start": opts["polish_gs_start"], "race_after": 0}

    def reporter(stage: str, round_: int | None = None):
        # Always a report, even without a progress callback: the optimizer then runs in chunks of ~0.2 s,
        # and Ctrl-C stops it after the running chunk (one uninterrupted program would run to its end).
        def report(ev):  # (returns None: the user's return value never stops the optimizer)
            if progress is None:
                return
            event = {"stage": stage, "done": ev["done"], "total": ev["total"],
                     "best": ev["best"], "elapsed": time.perf_counter() - t_start}
            if round_ is not None:
                event["round"] = round_
            if "phase" in ev:
                event["phase"] = ev["phase"]
            progress(event)

        return report

    # With lane_batch=1 one compiled program (one start per call) serves stage 2, whatever the number of
    # stabilized starts, and the polish: it is compiled ahead while stage 1 runs (lanes: the batch size given).
    lanes = X0.shape[0] if opts["lane_batch"] == 1 else None

    timings: dict[str, float] = {}
    compile_seconds = 0.0
    history: dict[str, list] = {"stage1": [], "stage2": []}
    status = HifooStatus.SUCCESS
    best_so_far: dict[str, Any] = {}
    f_best = math.inf  # the optimizer's value of the winner (inf until stage 2 gives one)
    r1 = r2 = None
    skipped_stage2 = stable_late = False
    # of the controller entries (each start has its own scale S0); the plant data are the programs' arguments
    hinf_obj = make_hinf_objective(plant, par, opts["stage2_margin"])
    # stage 1 goes on until a start is stable for stage 2 too (a start between the margins could not enter it)
    stage1_margin = max(opts["stability_margin"], opts["stage2_margin"])
    # Compile stage 2 and the verification on a second thread while stage 1 runs (XLA releases the
    # GIL while compiling); with a varying batch (lane_batch=None) only the verification is known.
    # The verification's frequency sweep, estimated from the sizes before the compile thread competes
    # for the cores (measured while it compiled, the estimate came out 2-3x high on 256-state plants).
    sweep_seconds = 0.0 if deadline is None else _verify_sweep_seconds(plant.nx + order, plant.nw, plant.nz)
    level_seconds = 0.0 if deadline is None else _verify_level_set_seconds(plant.nx + order, plant.nw, plant.nz)
    verify_seconds = sweep_seconds + level_seconds
    stop_compiling = threading.Event()
    if opts["background_compile"]:
        # (not the batch size: with lanes one per call, the programs do not depend on it)
        shapes = (hinf_obj.fun, lanes is None, X0.shape[1], plant.nx, plant.nw, plant.nz,
                  tuple(sorted(hinf_common.items())))

        def ahead(step: str, compile_it: Callable[[], None]) -> None:
            # A step the previous call of this structure skipped because it ended first (without a time
            # limit) is not compiled ahead again: the programs it did not need (gradient sampling, mostly)
            # would otherwise be traced on this thread in every warm call, and tracing holds the GIL the
            # threads that drive the starts need (HE1 order 0 warm: 1.6 s instead of 0.2 s).  If a later
            # call needs them, it compiles them when it gets there.
            key = (step,) + shapes
            if stop_compiling.is_set():
                if deadline is None:
                    _NOT_NEEDED_AHEAD.add(key)
                return
            if key not in _NOT_NEEDED_AHEAD:
                compile_it()

        def compile_ahead():  # in the order they are needed; gradient sampling last (it runs last)
            # With a time limit the verification comes first: it is always needed, and stage 2 does
            # not wait for its programs past the limit (it is skipped instead, see minimize).
            verify_program = lambda: precompile_hinf_info(plant.nx + order, plant.nw, plant.nz, rtol=VERIFY_RTOL)  # noqa: E731
            if deadline is not None:
                ahead("verify", verify_program)
            if lanes is not None:
                ahead("bfgs", lambda: precompile(hinf_obj.fun, lanes, X0.shape[1], args=hinf_obj.args,
                                                 gradient_sampling_programs=False, **hinf_common))
            if deadline is None:
                ahead("verify", verify_program)
            if lanes is not None:
                ahead("sampling", lambda: precompile(hinf_obj.fun, lanes, X0.shape[1], args=hinf_obj.args,
                                                     **hinf_common))
            if lanes is not None and opts["polish"]:
                ahead("polish", lambda: precompile(hinf_obj.fun, lanes, X0.shape[1], args=hinf_obj.args,
                                                   **polish_options))

        threading.Thread(target=compile_ahead, name="hifoojax-compile").start()
    try:
        # ---- stage 1 -------------------------------------------------------
        t = time.perf_counter()
        alpha_obj = make_abscissa_objective(plant, par)
        # Every stage leaves the final verification its time: its frequency sweep and its level set, both
        # estimated here from the sizes (on wide plants one stage-2 evaluation costs as much as the level
        # set, too late to learn it from stage 2), and after stage 2 also _VERIFY_EVALUATIONS measured
        # evaluations.  When the verification does not fit in the limit, stage 1 gets all the time, stage 2
        # is skipped, and the norm is verified only if the whole verification ends in time.
        verify_fits = deadline is None or deadline - time.perf_counter() > verify_seconds
        reserve = verify_seconds if verify_fits else 0.0

        def time_before_verify():  # seconds (negative: the verification alone will end past the limit)
            return math.inf if deadline is None else deadline - time.perf_counter() - reserve

        def remaining_before_verify():
            return max(min(remaining(), time_before_verify()), 1e-3)

        report1 = reporter("stage1")

        def stage1_progress(ev):
            # With a time limit, stage 1 ends at half of it once some start is stable, so that the
            # starts still unstable cannot leave stage 2 and the verification no time (COMPleib TL:
            # 29 of 30 s in stage 1, then 23 s over the limit).  (Half of the time left after the
            # reserve is before the reserve begins: a start stable only later ends stage 1 at once.)
            if report1 is not None:
                report1(ev)
            return (deadline is not None and ev["best"] < -stage1_margin
                    and time.perf_counter() > t_start + 0.5 * (float(time_limit) - reserve))

        # Stage 1 may use the verification's reserve while no start is stable (with nothing stable there
        # is nothing to verify): its progress report ends it as soon as one is.
        r1, interrupted = _or_points_reached(lambda: minimize(
            alpha_obj.fun, X0, args=alpha_obj.args, key=k_gs1, scale=S0, fvalquit=-stage1_margin,
            time_limit=remaining(), progress=stage1_progress,
            gs_unless_fvalquit=not opts["stage1_gs_if_stable"], **common))
        timings["stage1"] = time.perf_counter() - t
        compile_seconds += r1.compile_time
        history["stage1"] = _history_entries(r1, range(len(kinds)), kinds)
        alpha = np.asarray(r1.f)
        # (stage 2 counts abscissas >= -stage2_margin as unstable: such a start would have nothing to minimize)
        stable = np.isfinite(alpha) & (alpha < -opts["stage2_margin"])
        if interrupted and not stable.any():
            raise KeyboardInterrupt
        if not stable.any():
            i = int(np.argmin(np.where(np.isfinite(alpha), alpha, np.inf)))
            K = par.to_controller(r1.x[i])
            K = Controller.tree_unflatten(None, [np.asarray(M) for M in K.tree_flatten()[0]])
            starts = [StartRecord(kinds[j], float(alpha[j]), np.inf, int(r1.iterations[j]),
                                  int(r1.evaluations[j]), _unstable_start_label(int(r1.status[j])))
                      for j in range(len(kinds))]
            timings["total"] = time.perf_counter() - t_start
            # stopped by the clock (stage 1 leaves the verification's time, so it can end before the deadline)
            timed_out = deadline is not None and (time.perf_counter() >= deadline
                                                  or any(int(c) == OptStatus.TIME_LIMIT for c in r1.status))
            # (a plant no controller can stabilize says so, whatever stopped the run: more time would not help)
            reason = _unstabilizable_reason(plant)
            st = HifooStatus.TIME_LIMIT if timed_out and reason is None else HifooStatus.NOT_STABILIZED
            timings["compile"] = compile_seconds
            timings["run"] = timings["total"] - compile_seconds
            # a start never evaluated (its program was not compiled in time): its abscissa from NumPy
            a_i = float(alpha[i]) if np.isfinite(alpha[i]) else float(verified_abscissa(plant, K))
            return HifooResult(K, np.inf, a_i, st, {"dnorm": np.nan, "evaldist": np.nan},
                               starts, timings, order, plant.name, history=history, reason=reason, plant=plant)
        Xs, Ss = r1.x[stable], S0[stable]
        # a start stable only in the verification's reserve (stage 1 used it): the norm only if it still fits
        stable_late = time_before_verify() <= 0
        for j in np.flatnonzero(stable)[:1]:
            best_so_far["x"] = r1.x[j]

        # ---- stage 2 -------------------------------------------------------
        t = time.perf_counter()
        if interrupted:  # (in stage 1) the most stable point is verified and returned
            b = int(np.argmin(alpha[stable]))
            x_best, f_best, s_best = Xs[b], math.inf, Ss[b]
            cert = {"dnorm": np.nan, "evaldist": np.nan}
            status = HifooStatus.INTERRUPTED
        elif verify_fits and time_before_verify() > 0:
            r2, interrupted = _or_points_reached(lambda: _minimize_objective(
                hinf_obj, Xs, Ss, key=k_gs2, time_limit=remaining_before_verify(),
                reserve_evaluations=_VERIFY_EVALUATIONS, progress=reporter("stage2"),
                **stage2_options))
            compile_seconds += r2.compile_time
            history["stage2"] = _history_entries(r2, np.flatnonzero(stable), kinds)
            f2 = np.where(np.isfinite(r2.f), r2.f, np.inf)
            b = int(np.argmin(f2))
            x_best, f_best, s_best = r2.x[b], float(f2[b]), Ss[b]
            cert = {"dnorm": float(r2.dnorm[b]), "evaldist": float(r2.evaldist[b])}
            if interrupted:
                status = HifooStatus.INTERRUPTED
            elif any(int(s) == OptStatus.TIME_LIMIT for s in r2.status):
                status = HifooStatus.TIME_LIMIT
        else:  # no time left for stage 2: the most stable stage-1 point is verified and returned
            skipped_stage2 = True
            b = int(np.argmin(alpha[stable]))
            x_best, f_best, s_best = Xs[b], math.inf, Ss[b]
            cert = {"dnorm": np.nan, "evaldist": np.nan}
            status = HifooStatus.TIME_LIMIT
        timings["stage2"] = time.perf_counter() - t
        best_so_far["x"] = x_best

        # ---- polish (HIFOO's second hanso call), in rounds ------------------
        t = time.perf_counter()
        for round_ in range(opts["polish_rounds"]):
            if not (opts["polish"] and status is HifooStatus.SUCCESS and np.isfinite(f_best) and time_before_verify() > 0):
                break
            # From the best point, a fresh BFGS + GS in the start's coordinates (as HIFOO) and, with
            # polish_point_scale, a second one in coordinates relative to the point itself.
            Xp, Sp = x_best[None], s_best[None]
            if opts["polish_point_scale"]:
                Xp, Sp = np.stack([x_best, x_best]), np.stack([s_best, point_scale(x_best, s_best)])
            k_round = k_gs3 if round_ == 0 else jax.random.fold_in(k_gs3, 1 + round_)  # (round 0: the keys before rounds)
            if opts["polish_restarts"]:
                Xh = _restart_points(jax.random.fold_in(k_round, 1), x_best, scales["gains"], opts["polish_restarts"],
                                     opts["polish_perturbation_size"], same_coordinates=np.array_equal(s_best, scales["gains"]))
                Xp, Sp = np.concatenate([Xp, Xh]), np.concatenate([Sp, np.repeat(scales["gains"][None], len(Xh), 0)])
            r3, interrupted = _or_points_reached(lambda: _minimize_objective(
                hinf_obj, Xp, Sp, key=k_round, time_limit=remaining_before_verify(),
                reserve_evaluations=_VERIFY_EVALUATIONS, progress=reporter("polish", round_ + 1),
                **polish_options))
            compile_seconds += r3.compile_time
            f3 = np.where(np.isfinite(r3.f), r3.f, np.inf)
            j = int(np.argmin(f3))
            _append_polish(history["stage2"], int(np.flatnonzero(stable)[b]), select_lanes(r3, slice(j, j + 1)))
            f_before = f_best
            if np.isfinite(f3[j]) and f3[j] <= f_best:
                x_best, f_best = r3.x[j], float(f3[j])
                cert = {"dnorm": float(r3.dnorm[j]), "evaldist": float(r3.evaldist[j])}
                best_so_far["x"] = x_best
            if interrupted:
                status = HifooStatus.INTERRUPTED
            elif any(int(c) == OptStatus.TIME_LIMIT for c in r3.status):
                status = HifooStatus.TIME_LIMIT
            # another round only while the last one still lowered the value by more than polish_round_rtol
            if not f_best < f_before * (1.0 - opts["polish_round_rtol"]):
                break
        timings["polish"] = time.perf_counter() - t
    except KeyboardInterrupt:
        if "x" not in best_so_far:
            raise
        status = HifooStatus.INTERRUPTED
        x_best = best_so_far["x"]
        cert = {"dnorm": np.nan, "evaldist": np.nan}
    finally:
        # Do not wait: a compilation still running (stage 2 when nothing was stabilized) finishes
        # on its thread and is kept for the next call; the ones not started are skipped.
        stop_compiling.set()

    # ---- verification ------------------------------------------------------
    t = time.perf_counter()
    if progress is not None:
        progress({"stage": "verify", "done": 0, "total": 1, "best": math.inf, "elapsed": t - t_start})
    K = par.to_controller(x_best)
    K = Controller.tree_unflatten(None, [np.asarray(M) for M in K.tree_flatten()[0]])
    norm_skipped = ((not verify_fits or stable_late) and not opts["verify_over_limit"]
                    and status is not HifooStatus.INTERRUPTED
                    and time.perf_counter() + verify_seconds > deadline + _VERIFY_GRACE)
    if norm_skipped:  # stability only (eigenvalues, cheap); the norm would end far past the limit
        value, abscissa, omega, certified = np.nan, verified_abscissa(plant, K), np.nan, None
        status = HifooStatus.TIME_LIMIT
    else:
        # (under a limit the compiled level set is not awaited past it: verify's host level set instead)
        blocked = blocked_seconds()  # (the verification's own compilation counts as compile time too)
        value, abscissa, omega, certified = verify(plant, K, rtol=VERIFY_RTOL, deadline=deadline)
        if x_init is not None and np.isfinite(f_best) and not value <= f_best * (1 + 1e-6):
            # The verification found the winner worse than the optimizer saw it (an evaluation it exploited
            # was low): never return a controller worse than the one supplied (an ENNS order-6 run from
            # the order-5 controller, 1.130327, returned 1.131010 before a94ec8e's level-test fix).
            K_init = Controller.tree_unflatten(None, [np.asarray(M) for M in par.to_controller(x_init).tree_flatten()[0]])
            v_init, a_init, w_init, c_init = verify(plant, K_init, rtol=VERIFY_RTOL, deadline=deadline)
            if v_init < value:
                K, value, abscissa, omega, certified = K_init, v_init, a_init, w_init, c_init
        compile_seconds += blocked_seconds() - blocked
    timings["verify"] = time.perf_counter() - t
    if progress is not None:
        progress({"stage": "verify", "done": 1, "total": 1, "best": float(value),
                  "elapsed": time.perf_counter() - t_start})
    starts = []
    if r1 is not None:  # (after Ctrl-C in stage 2, r2 is None: the stabilized starts say INTERRUPTED)
        stab_idx = np.flatnonzero(stable)
        final = {j: i for i, j in enumerate(stab_idx)}
        for j in range(len(kinds)):
            if j in final and r2 is None:
                starts.append(StartRecord(kinds[j], float(r1.f[j]), np.nan, int(r1.iterations[j]),
                                          int(r1.evaluations[j]), "TIME_LIMIT" if skipped_stage2 else "INTERRUPTED"))
            elif j in final:
                i = final[j]
                starts.append(StartRecord(kinds[j], float(r1.f[j]), float(r2.f[i]),
                                          int(r1.iterations[j] + r2.iterations[i]),
                                          int(r1.evaluations[j] + r2.evaluations[i]), OptStatus(int(r2.status[i])).name))
            else:
                starts.append(StartRecord(kinds[j], float(r1.f[j]), np.inf, int(r1.iterations[j]),
                                          int(r1.evaluations[j]), _unstable_start_label(int(r1.status[j]))))
    timings["total"] = time.perf_counter() - t_start
    timings["compile"] = compile_seconds
    timings["run"] = timings["total"] - compile_seconds
    if norm_skipped and not abscissa < 0:  # cannot happen for a stage-1 point accepted as stable
        norm_skipped, value = False, np.inf
    if not np.isfinite(value) and not norm_skipped:  # cannot happen for a point the optimizer accepted; never hide it
        status = HifooStatus.NOT_STABILIZED
    if norm_skipped and abscissa < 0:
        warnings.warn(f"hifoo({plant.name or 'plant'}, order={order}): the verification of the closed-loop H-infinity "
                      f"norm would take about {verify_seconds:.0f} s, past time_limit={time_limit:g} s: "
                      f"the controller is returned verified stable (abscissa {abscissa:.4g}) with value NaN; raise "
                      f"time_limit, pass options={{'verify_over_limit': True}}, or call "
                      f"hj.hinfnorm(*hj.closed_loop(plant, result.controller))", HifooWarning, stacklevel=2)
    certified = bool(certified) if np.isfinite(value) else None
    if certified is False:
        warnings.warn(f"hifoo({plant.name or 'plant'}, order={order}): the final verification could not certify the "
                      f"closed-loop H-infinity norm to {VERIFY_RTOL:g} relative; value={value:.10g} is the largest "
                      f"gain found (result.value_certified is False)", HifooWarning, stacklevel=2)
    return HifooResult(K, float(value), float(abscissa), status, cert, starts, timings, order, plant.name,
                       peak_frequency=float(omega), history=history, value_certified=certified, plant=plant)


def _respects(K: Controller, plant: Plant, structure: Structure | None) -> bool:
    """Whether ``K`` has the fixed entries of ``structure`` (any controller respects None)."""
    try:
        Parameterization(K.order, plant.nu, plant.ny, structure).to_vector(K)
    except InvalidControllerError:
        return False
    return True


def _unstable_start_label(code: int) -> str:
    """The per-start status of a start that stage 1 left unstable: the clock's or Ctrl-C's stop, else
    ``NOT_STABILIZED`` (its optimizer may have converged, to an unstable point)."""
    return OptStatus(code).name if code in (OptStatus.TIME_LIMIT, OptStatus.INTERRUPTED) else "NOT_STABILIZED"


def _unstabilizable_reason(plant: Plant) -> str | None:
    """The PBH tests of :func:`~hifoojax.synthesis.fullorder.check_stabilizable_detectable` as a sentence
    (an unstable mode that no controller can move), or None when they pass."""
    from .fullorder import FullOrderError, check_stabilizable_detectable

    try:
        check_stabilizable_detectable(plant)
    except FullOrderError as exc:
        return str(exc)
    return None


def hifoo_orders(plant, orders: Sequence[int], **kwargs) -> list[HifooResult]:
    """Order continuation: each order starts from the previous order's best controller (padded).

    The previous controller is one of the starts, so the reported value never
    increases with the order.  Of the ``nrand`` other starts, half are
    perturbations of it and half are fresh random starts (option
    ``fresh_fraction`` = 0.5 here; pass another value in ``options`` to
    change it): a higher order often has a better basin that the previous
    controller's neighbourhood does not reach (ENNS order 5: 1.1603 from
    perturbations alone, 1.1421 from fresh starts).  ``kwargs`` are passed to
    :func:`hifoo` (``init`` is used only for the first order).  ``structure``
    may be one :class:`hj.Structure` for every order (one that fixes entries of
    ``Dk`` only fits them all) or a dict ``{order: Structure or None}``.  An
    order whose structure the padded previous controller does not respect starts
    afresh, and only there can the value exceed the previous order's.
    """
    plant = resolve_plant(plant)
    orders = list(orders)
    if not orders or any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0 for k in orders) \
            or any(b <= a for a, b in zip(orders, orders[1:])):
        raise ValueError(f"hifoo_orders: orders must be a non-empty increasing sequence of integers >= 0 (each order "
                         f"starts from the one before), got {orders!r}")
    results: list[HifooResult] = []
    init = kwargs.pop("init", None)
    structure = kwargs.pop("structure", None)
    if isinstance(structure, dict):
        missing = [k for k in orders if k not in structure]
        if missing:
            raise InvalidControllerError(f"structure: the dict has no entry for order(s) {missing}")
    kwargs["options"] = {"fresh_fraction": 0.5, **(kwargs.get("options") or {})}
    for k in orders:
        structure_k = structure.get(k) if isinstance(structure, dict) else structure
        previous_fits = (bool(results) and results[-1].status is not HifooStatus.NOT_STABILIZED
                         and results[-1].order <= k and _respects(results[-1].controller.padded(k), plant, structure_k))
        if previous_fits:
            init = results[-1].controller
        elif results:
            init = None
        res = hifoo(plant, k, init=init, structure=structure_k, **kwargs)
        if previous_fits and res.value > results[-1].value:
            # keep monotone: the padded previous controller is itself a valid order-k design
            prev = results[-1]
            Kp = prev.controller.padded(k)
            # (under a limit, its compiled level set is not awaited: it may still be compiling)
            value, abscissa, omega, certified = verify(
                plant, Kp, deadline=None if kwargs.get("time_limit") is None else time.perf_counter())
            res = dataclasses.replace(res, controller=Kp, value=value, spectral_abscissa=abscissa,
                                      peak_frequency=omega, value_certified=bool(certified))
        results.append(res)
    return results
