"""Bundled benchmark plants: COMPleib v1.1 (Leibfritz) and Enns' four-disk system.

COMPleib: F. Leibfritz, "COMPleib: COnstrained Matrix-optimization Problem
library - a collection of test examples for nonlinear semidefinite programs,
control system design and related problems", 2004.  ENNS: Zhou, Doyle and
Glover, *Robust and Optimal Control*, 1996, p. 517.
"""

from __future__ import annotations

import difflib
import functools
import json
import os
import zipfile
from importlib import resources

import numpy as np

from ..errors import InvalidPlantError
from ..systems.plant import Plant

_NPZ_KEYS = {"A": "A", "B1": "B1", "B2": "B", "C1": "C1", "C2": "C", "D11": "D11", "D12": "D12", "D21": "D21"}


def _data_dir():
    return resources.files(__package__)


@functools.lru_cache(maxsize=1)
def _index() -> dict[str, dict[str, int]]:
    with (_data_dir() / "compleib" / "index.json").open() as fh:
        return json.load(fh)


def compleib_names() -> list[str]:
    """Names of the 149 bundled COMPleib plants, sorted."""
    return sorted(_index())


def plant_sizes() -> dict[str, dict[str, int]]:
    """``{name: {"nx", "nw", "nu", "nz", "ny"}}`` for every bundled plant (COMPleib and ENNS)."""
    sizes = dict(_index())
    sizes["ENNS"] = {"nx": 8, "nw": 2, "nu": 1, "nz": 2, "ny": 1}
    return dict(sorted(sizes.items()))


def _from_arrays(arrays, name: str) -> Plant:
    """A plant from a mapping of array names (``.npz`` or ``.mat`` variables) to arrays.

    Only the plant's blocks are read (``B``/``C`` stand for ``B2``/``C2``); other
    entries are ignored.  The arrays go to :class:`Plant` unconverted, so its
    validation judges them (complex, non-numeric, wrong shapes) and names the block.
    """
    blocks = {}
    for ours, theirs in {**_NPZ_KEYS, "D22": "D22"}.items():
        key = ours if ours in arrays else theirs if theirs in arrays else None
        if key is None and ours in ("A", "B1", "B2", "C1", "C2"):
            raise InvalidPlantError(f"{name}: missing array {ours!r} (or {theirs!r})")
        blocks[ours] = None if key is None else arrays[key]
    return Plant(**blocks, name=name)


def _from_npz(source, name: str) -> Plant:
    if isinstance(source, str) and not zipfile.is_zipfile(source):
        raise InvalidPlantError(f"{source}: not a NumPy .npz archive (np.savez writes one)")
    with np.load(source) as z:
        return _from_arrays({k: z[k] for k in z.files}, name)


def _from_mat(path: str, name: str) -> Plant:
    """A plant from a MATLAB ``.mat`` file (sparse matrices made dense; other variables ignored)."""
    import scipy.sparse
    from scipy.io import loadmat

    raw = {k: v for k, v in loadmat(path).items() if not k.startswith("__")}
    return _from_arrays({k: v.toarray() if scipy.sparse.issparse(v) else v for k, v in raw.items()}, name)


def compleib(name: str) -> Plant:
    """A bundled COMPleib plant by name (case-insensitive), ``D22 = 0``.

    Raises:
        KeyError: unknown name; the message lists close matches.
    """
    key = str(name).strip().upper()
    idx = _index()
    if key not in idx:
        close = difflib.get_close_matches(key, list(idx), n=5, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else "; see hifoojax.compleib_names()"
        raise KeyError(f"unknown COMPleib plant {name!r}{hint}")
    with (_data_dir() / "compleib" / f"{key}.npz").open("rb") as fh:
        return _from_npz(fh, key)


def enns() -> Plant:
    """Enns' 8-state four-disk plant (full-order optimum 1.12669)."""
    with (_data_dir() / "ENNS.npz").open("rb") as fh:
        return _from_npz(fh, "ENNS")


def load_plant(name_or_path) -> Plant:
    """A plant from a COMPleib name, ``"ENNS"``, or a ``.npz`` / ``.mat`` file.

    Files hold the arrays ``A, B1, B2 (or B), C1, C2 (or C), D11, D12, D21``
    and optionally ``D22``; missing ``D`` blocks are zero.
    """
    if isinstance(name_or_path, Plant):
        return name_or_path
    text = os.fspath(name_or_path)
    if os.path.isfile(text) and not text.lower().endswith((".npz", ".mat")):
        raise InvalidPlantError(f"{text}: unsupported plant file type (expected a .npz or .mat file)")
    if text.lower().endswith(".npz"):
        return _from_npz(text, os.path.splitext(os.path.basename(text))[0])
    if text.lower().endswith(".mat"):
        return _from_mat(text, os.path.splitext(os.path.basename(text))[0])
    if text.strip().upper() == "ENNS":
        return enns()
    return compleib(text)


def resolve_plant(plant) -> Plant:
    """Accept an ``hj.Plant``, a bundled name, a file path, or ``(StateSpace, nmeas, ncon)``."""
    if isinstance(plant, Plant):
        return plant
    if isinstance(plant, (tuple, list)) and len(plant) == 3:
        return Plant.from_statespace(*plant)
    if hasattr(plant, "A") and hasattr(plant, "B"):
        raise InvalidPlantError("a StateSpace plant needs its partition: pass (sys, nmeas, ncon)")
    if not isinstance(plant, (str, bytes)) and not hasattr(plant, "__fspath__"):
        raise InvalidPlantError(f"expected an hj.Plant, a bundled plant name, a .npz/.mat path or (StateSpace, nmeas, "
                                f"ncon), got {type(plant).__name__}")
    return load_plant(plant)
