"""Order-0 ``hj.hifoo`` over the bundled COMPleib library, every finite value re-verified.

For each selected plant (smallest first) the sweep runs
``hj.hifoo(plant, order=0, nrand=..., time_limit=..., seed=...)`` inside
``try/except`` and appends one JSON line to ``--out`` as soon as the plant is
done.  A rerun with the same file skips the plants already recorded, so an
interrupted sweep loses at most the plant it was working on.

Every finite value is checked independently of hifoojax's own code: the closed
loop is rebuilt here with NumPy (lower LFT), its eigenvalues must lie strictly
in the open left half plane, and the H-infinity norm must agree within
``--verify-rtol`` (1e-6) relative with the reference of ``tests/reference.py``
(the largest of SLICOT AB13DD with and without equilibration and a refined
dense frequency sweep).  Where that float64 reference disagrees (it can: closed
loops with gains of 1e13 occur, e.g. FS), closed loops of up to 60 states are
re-checked in 40-digit mpmath arithmetic at the peaks claimed by hifoo, AB13DD
and the sweep, and that decides.  The outcome is the ``verification`` field of
the record (``verified`` True/False/None, ``method``, ``problems``, the numbers).

    nice -n 10 python bench/compleib_sweep.py --max-states 20 --out /tmp/sweep_small.jsonl
    nice -n 10 python bench/compleib_sweep.py --time-limit 20 --out bench/results/compleib_sweep.jsonl
    python bench/compleib_sweep.py --summary-only --out bench/results/compleib_sweep.jsonl
    python bench/compleib_sweep.py --reverify --out bench/results/compleib_sweep.jsonl

``--reverify`` redoes the verification of unverified records from the stored
controllers (no new hifoo runs).  To sweep one fixed version while the tree
changes, export it and put it first on the path::

    git archive HEAD | tar -x -C /tmp/src
    PYTHONPATH=/tmp/src HIFOOJAX_SWEEP_VERSION=$(git rev-parse --short HEAD) \
        nice -n 10 python /tmp/src/bench/compleib_sweep.py --time-limit 20 --out /tmp/full.jsonl

Each plant runs in its own child process (``--in-process`` to run them all in
this one), so a segfault, an out-of-memory kill or a hang (``--hard-timeout``)
becomes a ``crash`` record instead of ending the sweep.  The exit code is 1 if
any recorded plant crashed or has an unverified value.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import traceback

import numpy as np

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(_HERE), "tests"))

import hifoojax as hj  # noqa: E402
from reference import ab13dd, single_threaded_blas, sweep_lower_bound  # noqa: E402  (tests/reference.py: slycot + NumPy)

#: Relative agreement required between a reported value and the AB13DD/sweep reference.
VERIFY_RTOL = 1e-6


# ---------------------------------------------------------------------------
# plant selection and the results file
# ---------------------------------------------------------------------------


def select_plants(names=None, min_states=0, max_states=None) -> list[str]:
    """COMPleib names to run, smallest state dimension first (ties by name)."""
    sizes = hj.plant_sizes()
    pool = hj.compleib_names()
    if names:
        wanted = [n.strip().upper() for n in names]
        unknown = [n for n in wanted if n not in pool]
        if unknown:
            raise SystemExit(f"unknown COMPleib plant(s): {', '.join(unknown)}")
        pool = wanted
    chosen = [n for n in pool if sizes[n]["nx"] >= min_states and (max_states is None or sizes[n]["nx"] <= max_states)]
    return sorted(chosen, key=lambda n: (sizes[n]["nx"], n))


def load_records(path: str) -> list[dict]:
    """All complete JSON lines of ``path`` (a torn last line, from a killed run, is ignored)."""
    if not os.path.exists(path):
        return []
    records = []
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                print(f"warning: ignoring a malformed line in {path}: {line[:80]!r}", file=sys.stderr)
    return records


def append_record(path: str, record: dict) -> None:
    """Append one JSON line and flush it to disk (after repairing a torn last line)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    needs_newline = os.path.exists(path) and os.path.getsize(path) > 0 and not _ends_with_newline(path)
    with open(path, "a") as fh:
        if needs_newline:
            fh.write("\n")
        fh.write(json.dumps(_clean(record), sort_keys=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _ends_with_newline(path: str) -> bool:
    with open(path, "rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


def _clean(obj):
    """JSON-safe copy: NumPy scalars to Python, non-finite floats to the strings 'inf', '-inf', 'nan'."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    return obj


def _num(v) -> float:
    """A float from a record field ('inf' strings included; None -> nan)."""
    return float("nan") if v is None else float(v)


# ---------------------------------------------------------------------------
# independent verification (NumPy closed loop, slycot AB13DD, dense sweep)
# ---------------------------------------------------------------------------


def numpy_closed_loop(plant, K):
    """``Fl(G, K)`` as NumPy arrays, written out here (positive feedback, ``F = I - Dk D22``)."""
    P = plant.arrays()
    k = K.arrays()
    n, nk = P["A"].shape[0], k["Ak"].shape[0]
    F = np.eye(P["B2"].shape[1]) - k["Dk"] @ P["D22"]
    L = np.vstack([P["B2"], k["Bk"] @ P["D22"]])
    R = np.hstack([k["Dk"] @ P["C2"], k["Ck"]])
    FiR = np.linalg.solve(F, R)
    FiDD = np.linalg.solve(F, k["Dk"] @ P["D21"])
    A = np.block([[P["A"], np.zeros((n, nk))], [k["Bk"] @ P["C2"], k["Ak"]]]) + L @ FiR
    B = np.vstack([P["B1"], k["Bk"] @ P["D21"]]) + L @ FiDD
    C = np.hstack([P["C1"], np.zeros((P["C1"].shape[0], nk))]) + P["D12"] @ FiR
    D = P["D11"] + P["D12"] @ FiDD
    return A, B, C, D


def reference_norm(A, B, C, D) -> dict:
    """AB13DD with and without equilibration, a refined sweep, and their maximum (tests/reference.py).

    An AB13DD call that raises (ISS2's 270-state loop: "the QR algorithm did not converge" without
    equilibration) is recorded in ``ab13dd_failed`` and left out; the others decide.
    """
    out: dict = {"ab13dd_failed": []}
    vals, freqs = [], []
    for key, equilibrate in (("ab13dd_equilibrated", True), ("ab13dd_plain", False)):
        try:
            g, w = ab13dd(A, B, C, D, equilibrate)
        except Exception as exc:  # (slycot raises SlycotArithmeticError)
            out[key] = math.nan
            out["ab13dd_failed"].append(f"{key}: {type(exc).__name__}: {' '.join(str(exc).split())}")
            continue
        out[key] = g
        vals.append(g)
        freqs.append(w)
    lb, w_lb = sweep_lower_bound(A, B, C, D)
    out.update(sweep_lower_bound=lb, reference=max([*vals, lb]), reference_frequencies=[*freqs, w_lb])
    return out


def verify_result(plant, res, rtol: float = VERIFY_RTOL) -> dict:
    """Independent check of one :class:`hj.HifooResult` (see :func:`verify_controller`)."""
    return verify_controller(plant, res.controller, res.value, res.spectral_abscissa, res.peak_frequency, rtol)


def verify_controller(plant, K, value: float, abscissa: float, peak: float, rtol: float = VERIFY_RTOL) -> dict:
    """Independent check of a reported ``(value, abscissa)``; ``verified`` is True, False, or None (no finite value).

    Float64 first: NumPy eigenvalues of the NumPy closed loop and the AB13DD/sweep reference.  If
    the value disagrees with that reference, the float64 references may themselves be wrong (closed
    loops with gains of 1e13 occur); for up to :data:`MP_MAX_STATES` states the check is then redone
    in 40-digit arithmetic (:func:`high_precision_check`) and decides.
    """
    out: dict = {"verified": None, "problems": [], "method": "float64"}
    try:
        A, B, C, D = numpy_closed_loop(plant, K)
        if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
            out["problems"].append("closed loop has non-finite entries")
            out["verified"] = False if math.isfinite(value) else None
            return out
        alpha = float(np.max(np.linalg.eigvals(A).real))
        out["abscissa_numpy"] = alpha
        _check_abscissa(out, alpha, abscissa, np.linalg.norm(A, 1))
        if math.isnan(value):  # hifoo had no time to verify the norm: only the stability claim is checked
            out["norm_not_computed"] = True
            if not alpha < 0:
                out["problems"].append(f"value NaN (norm not computed) but closed-loop abscissa {alpha:.3g} >= 0")
                out["verified"] = False
            return out
        if not math.isfinite(value):
            if alpha < 0:
                out["problems"].append(f"value is {value} but the returned controller is stabilizing (abscissa {alpha:.3g})")
            return out
        if not alpha < 0:
            out["problems"].append(f"finite value {value:.6g} but closed-loop abscissa {alpha:.3g} >= 0")
            out["verified"] = False
            return out
        ref = reference_norm(A, B, C, D)
        out.update(ref)
        rel = abs(value - ref["reference"]) / max(ref["reference"], 1e-300)
        out["relative_error"] = rel
        if not rel <= rtol:
            msg = f"value {value:.12g} vs float64 reference {ref['reference']:.12g} (rel {rel:.2e} > {rtol:g})"
            if A.shape[0] <= MP_MAX_STATES:
                out["float64_disagreement"] = msg
                out["method"] = "mpmath (float64 reference disagreed)"
                hp = high_precision_check(plant, K, [peak, *ref["reference_frequencies"]])
                out.update(hp)
                rel = abs(value - hp["mp_value"]) / hp["mp_value"]
                out["relative_error"] = rel
                if not rel <= rtol:
                    out["problems"].append(f"value {value:.12g} vs 40-digit {hp['mp_value']:.12g} (rel {rel:.2e}); {msg}")
                if not hp["mp_abscissa"] < 0:
                    out["problems"].append(f"40-digit closed-loop abscissa {hp['mp_abscissa']:.3g} >= 0")
            else:
                out["problems"].append(msg)
        out["verified"] = not out["problems"]
    except Exception as exc:  # a failing reference is an unverified value, never a crash of the sweep
        out["problems"].append(f"verification raised {type(exc).__name__}: {exc}")
        out["verified"] = False if math.isfinite(value) else None
    return out


# ---------------------------------------------------------------------------
# high-precision fallback (mpmath)
# ---------------------------------------------------------------------------

#: Largest closed loop checked in 40-digit arithmetic (cost grows as n^3 per frequency).
MP_MAX_STATES = 60
_MP_DIGITS = 40


def mp_closed_loop(plant, K):
    """The closed loop in mpmath arithmetic, from the exact float64 data of plant and controller."""
    import mpmath

    P, k = plant.arrays(), K.arrays()
    M = {name: mpmath.matrix(np.asarray(v).tolist()) if np.size(v) else None for name, v in {**P, **k}.items()}
    if k["Ak"].size:
        raise NotImplementedError("the 40-digit check covers static controllers (order 0) only")
    Fi = mpmath.inverse(mpmath.eye(P["B2"].shape[1]) - M["Dk"] * M["D22"])
    G = Fi * M["Dk"]  # u = (I - Dk D22)^-1 Dk (C2 x + D21 w)
    A = M["A"] + M["B2"] * G * M["C2"]
    B = M["B1"] + M["B2"] * G * M["D21"]
    C = M["C1"] + M["D12"] * G * M["C2"]
    D = M["D11"] + M["D12"] * G * M["D21"]
    return A, B, C, D


def mp_sigma(sys_mp, w):
    """``sigma_max(C (j w I - A)^-1 B + D)`` in mpmath (``w = inf`` gives ``sigma_max(D)``)."""
    import mpmath

    A, B, C, D = sys_mp
    if mpmath.isinf(w):
        return max(mpmath.svd_c(D + 0j * D, compute_uv=False))
    n = A.rows
    Z = mpmath.mpc(0, w) * mpmath.eye(n) - A
    X = mpmath.lu_solve(Z, B) if B.cols == 1 else _mp_solve_columns(Z, B)
    return max(mpmath.svd_c(C * X + D, compute_uv=False))


def _mp_solve_columns(Z, B):
    import mpmath

    X = mpmath.matrix(Z.rows, B.cols)
    for j in range(B.cols):
        col = mpmath.lu_solve(Z, B[:, j])
        for i in range(Z.rows):
            X[i, j] = col[i]
    return X


def _mp_refine(sys_mp, w0):
    """Local maximization of :func:`mp_sigma` around ``w0`` (relative pattern steps 1e-2 ... 1e-10)."""
    import mpmath

    w_best = mpmath.mpf(w0)
    s_best = mp_sigma(sys_mp, w_best)
    if mpmath.isinf(w_best) or w_best <= 0:
        return s_best, w_best
    for rel in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
        moved = True
        while moved:
            moved = False
            for step in (-rel, rel):
                w = w_best * (1 + step)
                s = mp_sigma(sys_mp, w)
                if s > s_best:
                    s_best, w_best, moved = s, w, True
    return s_best, w_best


def high_precision_check(plant, K, frequencies) -> dict:
    """The largest 40-digit ``sigma_max`` over local maxima near ``frequencies``, and the 40-digit abscissa.

    The value is an exactly evaluated gain, a lower bound of the true norm; the candidates are
    the peaks claimed by hifoo, by both AB13DD calls and by the sweep.
    """
    import mpmath

    with mpmath.workdps(_MP_DIGITS):
        sys_mp = mp_closed_loop(plant, K)
        best, w_best = mpmath.mpf(0), None
        for w in frequencies:
            if w is None or not (w == w) or w < 0:  # NaN or negative
                continue
            s, wr = _mp_refine(sys_mp, w)
            if s > best:
                best, w_best = s, wr
        eigs = mpmath.eig(sys_mp[0], left=False, right=False)
        return {"mp_value": float(best), "mp_peak_frequency": float(w_best),
                "mp_abscissa": float(max(mpmath.re(e) for e in eigs)), "mp_digits": _MP_DIGITS}


def _check_abscissa(out: dict, alpha_np: float, alpha_reported: float, anorm: float) -> None:
    """Flag a reported spectral abscissa that disagrees with NumPy's (eigenvalue round-off allowed)."""
    tol = 1e-6 * (1.0 + abs(alpha_np)) + 1e-8 * anorm
    if math.isfinite(alpha_reported) and abs(alpha_reported - alpha_np) > tol:
        out["problems"].append(f"reported abscissa {alpha_reported:.12g} vs NumPy {alpha_np:.12g}")


# ---------------------------------------------------------------------------
# one plant
# ---------------------------------------------------------------------------


def run_plant(name: str, args) -> dict:
    """Run hifoo on one plant and return its record (never raises)."""
    sizes = hj.plant_sizes()[name]
    rec = {"plant": name, **{k: sizes[k] for k in ("nx", "nw", "nu", "nz", "ny")}, "order": 0,
           "nrand": args.nrand, "seed": args.seed, "time_limit": args.time_limit, "code_version": code_version()}
    t0 = time.perf_counter()
    try:
        plant = hj.compleib(name)
        res = hj.hifoo(plant, order=0, nrand=args.nrand, seed=args.seed, time_limit=args.time_limit)
    except Exception as exc:  # noqa: BLE001  (a crash is a record, not the end of the sweep)
        wall = time.perf_counter() - t0
        lines = traceback.format_exc().strip().splitlines()
        rec.update(status="crash", error=lines[-1] if lines else repr(exc), traceback="\n".join(lines[-12:]),
                   wall_time=wall, overrun=wall - args.time_limit, verification={"verified": None, "problems": []})
        return rec
    wall = time.perf_counter() - t0
    rec.update(status=res.status.value, value=res.value, spectral_abscissa=res.spectral_abscissa,
               peak_frequency=res.peak_frequency, value_certified=res.value_certified,
               starts=res.to_dict()["starts"],
               certificate=res.certificate, wall_time=wall,
               overrun=wall - args.time_limit, timings=res.timings,
               controller={k: v.tolist() for k, v in res.controller.arrays().items()})
    t1 = time.perf_counter()
    with single_threaded_blas():  # thousands of tiny LAPACK calls: threads only cost (80x on a loaded machine)
        rec["verification"] = verify_result(plant, res, args.verify_rtol)
    rec["verify_time"] = time.perf_counter() - t1
    rec["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rec["memory_maps"] = _memory_maps()
    return rec


def code_version() -> str:
    """``$HIFOOJAX_SWEEP_VERSION`` if set (e.g. the commit of an exported tree), else ``git describe`` of this checkout."""
    if os.environ.get("HIFOOJAX_SWEEP_VERSION"):
        return os.environ["HIFOOJAX_SWEEP_VERSION"]
    try:
        out = subprocess.run(["git", "-C", _HERE, "describe", "--always", "--dirty"], capture_output=True, text=True,
                             timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_isolated(name: str, args) -> dict:
    """Run one plant in a child process, so that a segfault, an OOM kill or a hang is recorded as a crash.

    A child that burns less than :data:`IDLE_CPU_SECONDS` of CPU in :data:`IDLE_WINDOW` seconds is
    deadlocked (seen: XLA:CPU threads all waiting in a batched LAPACK call) and is killed at once;
    any child is killed after the hard timeout.
    """
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--nrand", str(args.nrand),
           "--time-limit", str(args.time_limit), "--seed", str(args.seed), "--verify-rtol", str(args.verify_rtol)]
    hard = args.hard_timeout if args.hard_timeout else max(10 * args.time_limit, args.time_limit + 900)
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        why = _watch(proc, hard)
        out.seek(0), err.seek(0)
        stdout, stderr = out.read(), err.read()
    wall = time.perf_counter() - t0
    if why:
        tail = (stderr.strip().splitlines() or [""])[-1]
        return _crash_record(name, args, f"{why}{': ' + tail if tail else ''}", wall)
    lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
    if proc.returncode == 0 and lines:
        return json.loads(lines[-1])
    last = (stderr.strip().splitlines() or ["(no output)"])[-1]
    return _crash_record(name, args, f"worker exit code {proc.returncode}: {last}", wall)


#: A worker using less CPU than this over the window is deadlocked.
IDLE_CPU_SECONDS, IDLE_WINDOW = 2.0, 180.0


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc; +inf if unreadable, i.e. never idle)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.inf


def _watch(proc, hard: float) -> str | None:
    """Wait for ``proc``; kill it and say why if it hangs (idle) or runs past ``hard`` seconds."""
    t0 = time.perf_counter()
    mark_t, mark_cpu = t0, _cpu_seconds(proc.pid)
    while True:
        try:
            proc.wait(timeout=5)
            return None
        except subprocess.TimeoutExpired:
            pass
        now, cpu = time.perf_counter(), _cpu_seconds(proc.pid)
        if now - t0 > hard:
            why = f"hang: worker killed after the hard timeout of {hard:.0f} s"
        elif now - mark_t >= IDLE_WINDOW and cpu - mark_cpu < IDLE_CPU_SECONDS:
            why = f"hang: worker deadlocked ({cpu - mark_cpu:.1f} s CPU in {now - mark_t:.0f} s), killed after {now - t0:.0f} s"
        else:
            if now - mark_t >= IDLE_WINDOW:
                mark_t, mark_cpu = now, cpu
            continue
        proc.kill()
        proc.wait()
        return why


def _crash_record(name: str, args, error: str, wall: float) -> dict:
    """The record of a plant whose worker process died (no result to verify)."""
    sizes = hj.plant_sizes()[name]
    return {"plant": name, **{k: sizes[k] for k in ("nx", "nw", "nu", "nz", "ny")}, "order": 0,
            "nrand": args.nrand, "seed": args.seed, "time_limit": args.time_limit, "status": "crash",
            "error": error, "wall_time": wall, "overrun": wall - args.time_limit,
            "verification": {"verified": None, "problems": []}}


def controller_from_record(c: dict):
    """The :class:`hj.Controller` stored in a record (nested lists; empty blocks for order 0)."""
    Dk = np.asarray(c["Dk"], float)
    nu, ny = Dk.shape
    nk = len(c["Ak"])
    return hj.Controller(np.reshape(np.asarray(c["Ak"], float), (nk, nk)), np.reshape(np.asarray(c["Bk"], float), (nk, ny)),
                         np.reshape(np.asarray(c["Ck"], float), (nu, nk)), Dk)


def reverify_records(path: str, rtol: float) -> int:
    """Recompute the verification of every record whose value is unverified, from its stored controller.

    The file is rewritten atomically (a temporary file renamed over it).  Returns how many were redone.
    """
    records, redone = load_records(path), 0
    for rec in records:
        if (rec.get("verification") or {}).get("verified") is not False or "controller" not in rec:
            continue
        K = controller_from_record(rec["controller"])
        with single_threaded_blas():
            rec["verification"] = verify_controller(hj.compleib(rec["plant"]), K, _num(rec["value"]),
                                                    _num(rec["spectral_abscissa"]), _num(rec.get("peak_frequency")), rtol)
        rec["reverified"] = True
        redone += 1
        print(f"re-verified {rec['plant']}: verified={rec['verification']['verified']} "
              f"{'; '.join(rec['verification']['problems'])}", flush=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        for rec in records:
            fh.write(json.dumps(_clean(rec)) + "\n")
    os.replace(tmp, path)
    return redone


def _release_memory() -> None:
    """Drop compiled programs when the process nears the kernel's mapping limit.

    Programs are keyed by shapes (the plant's matrices are arguments), so plants of equal shapes
    (103 distinct shapes among the 149 plants) reuse them; hifoojax clears its caches by itself above
    half of ``vm.max_map_count`` (each plant's programs take ~4500 mappings of the 65530 allowed).
    """
    from hifoojax import _memory_maps

    _memory_maps.relieve_pressure(force_check=True)
    gc.collect()


def _memory_maps() -> int:
    """Number of memory mappings of this process (Linux; -1 elsewhere): compiled programs use them up."""
    try:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return -1


# ---------------------------------------------------------------------------
# summary
# ---------------------------------------------------------------------------


def failures(records: list[dict]) -> list[tuple[str, str]]:
    """``(plant, reason)`` for every crash, unverified value and verification problem."""
    out = []
    for r in records:
        v = r.get("verification") or {}
        if r["status"] == "crash":
            out.append((r["plant"], f"crash: {r.get('error')}"))
        elif v.get("verified") is False or v.get("problems"):
            out.append((r["plant"], f"{r['status']}, value {r.get('value')}: " + "; ".join(v.get("problems") or ["unverified"])))
        elif v.get("verified") is None and math.isfinite(_num(r.get("value"))):
            out.append((r["plant"], f"finite value {r.get('value')} was not verified"))
    return out


def summary(records: list[dict], expected: list[str] | None = None) -> str:
    """Human-readable summary: statuses, verification counts, slowest plants, worst overrun, failures."""
    lines = [f"{len(records)} plants recorded" + (f" of {len(expected)} selected" if expected is not None else "")]
    if expected is not None:
        missing = sorted(set(expected) - {r["plant"] for r in records})
        if missing:
            lines.append(f"not yet run ({len(missing)}): {' '.join(missing)}")
    counts: dict[str, int] = {}
    for r in records:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    ver = [(r.get("verification") or {}).get("verified") for r in records]
    lines.append(f"finite values: verified {sum(v is True for v in ver)}, unverified {sum(v is False for v in ver)}; "
                 f"no finite value to verify {sum(v is None for v in ver)}")
    skipped = [r["plant"] for r in records if (r.get("verification") or {}).get("norm_not_computed")]
    if skipped:
        lines.append(f"stabilized, norm not computed within the limit (its verification alone would overrun): "
                     f"{len(skipped)} ({' '.join(skipped)})")
    if records:
        slow = sorted(records, key=lambda r: -_num(r.get("wall_time")))[:10]
        lines.append("slowest: " + ", ".join(f"{r['plant']} ({r['nx']} st) {_num(r['wall_time']):.1f}s" for r in slow))
        finished = [r for r in records if r["status"] != "crash"] or records
        worst = max(finished, key=lambda r: _num(r.get("overrun")))
        lines.append(f"worst time-limit overrun of a finished run: {_num(worst['overrun']):+.2f}s ({worst['plant']}, "
                     f"{worst['nx']} states, wall {_num(worst['wall_time']):.1f}s, limit {worst['time_limit']}s)")
        over = sorted(_num(r.get("overrun")) for r in finished)
        lines.append(f"overrun of finished runs: median {over[len(over) // 2]:+.1f}s, "
                     f"over 5 s: {sum(o > 5 for o in over)} of {len(over)}")
        hp = [r["plant"] for r in records if (r.get("verification") or {}).get("method", "").startswith("mpmath")]
        if hp:
            lines.append(f"float64 AB13DD/sweep reference disagreed, decided in 40 digits: {len(hp)} ({' '.join(hp)})")
        rels = [_num(r["verification"].get("relative_error")) for r in records
                if (r.get("verification") or {}).get("verified") is True]
        rels = [x for x in rels if math.isfinite(x)]
        if rels:
            lines.append(f"largest relative error vs AB13DD/sweep among verified values: {max(rels):.2e}")
    fails = failures(records)
    lines.append(f"failures: {len(fails)}")
    lines.extend(f"  {p}: {why}" for p, why in fails)
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="compleib_sweep.jsonl", help="JSONL results file (appended; resumed)")
    p.add_argument("--names", nargs="+", help="only these plants (space or comma separated)")
    p.add_argument("--min-states", type=int, default=0)
    p.add_argument("--max-states", type=int, default=None)
    p.add_argument("--nrand", type=int, default=3)
    p.add_argument("--time-limit", type=float, default=30.0, help="seconds, passed to hj.hifoo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verify-rtol", type=float, default=VERIFY_RTOL)
    p.add_argument("--in-process", dest="isolate", action="store_false",
                   help="run all plants in this process (default: one child process per plant, so that a "
                        "segfault or an out-of-memory kill is recorded as a crash instead of ending the sweep)")
    p.add_argument("--hard-timeout", type=float, default=None,
                   help="kill a worker after this many seconds (default max(10 x limit, limit + 900))")
    p.add_argument("--summary-only", action="store_true", help="print the summary of --out and exit")
    p.add_argument("--reverify", action="store_true",
                   help="redo the verification of the unverified records of --out from their stored controllers "
                        "(with the 40-digit fallback), rewrite the file, print the summary")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.names:
        args.names = [n for item in args.names for n in item.split(",") if n]
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(_clean(run_plant(args.worker, args))), flush=True)
        return 0
    selected = select_plants(args.names, args.min_states, args.max_states)
    if args.reverify:
        reverify_records(args.out, args.verify_rtol)
    records = load_records(args.out)
    if not (args.summary_only or args.reverify):
        done = {r["plant"] for r in records}
        todo = [n for n in selected if n not in done]
        print(f"{len(selected)} plants selected, {len(selected) - len(todo)} already in {args.out}, {len(todo)} to run",
              flush=True)
        for i, name in enumerate(todo, 1):
            rec = run_isolated(name, args) if args.isolate else run_plant(name, args)
            append_record(args.out, rec)
            records.append(json.loads(json.dumps(_clean(rec))))
            v = rec.get("verification", {})
            print(f"[{i}/{len(todo)}] {name:16s} nx={rec['nx']:<4d} {rec['status']:15s} value={_num(rec.get('value')):.6g} "
                  f"wall={rec['wall_time']:.1f}s verified={v.get('verified')} {'; '.join(v.get('problems', []))}"
                  f"{rec.get('error', '')}", flush=True)
            if not args.isolate:
                _release_memory()
    chosen = set(selected)
    shown = [r for r in records if r["plant"] in chosen]
    print(summary(shown, selected), flush=True)
    return 1 if failures(shown) else 0


if __name__ == "__main__":
    sys.exit(main())
