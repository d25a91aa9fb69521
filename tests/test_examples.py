"""Smoke tests: every example runs as a user runs it (a fresh interpreter) and prints checked numbers.

The numbers are checked against references that do not come from the example's
own design: published HIFOO values, the full-order optimum (a lower bound for
every fixed-order controller) and python-control.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import hifoojax as hj

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ENV = dict(os.environ, JAX_PLATFORMS="cpu")
NUM = r"([-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?)"


def run_example(name: str, *args: str, timeout: float = 300) -> str:
    p = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                       env=ENV, timeout=timeout, cwd=EXAMPLES.parent)
    assert p.returncode == 0, f"{name} failed:\n{p.stdout}\n{p.stderr[-3000:]}"
    return p.stdout


def number_after(text: str, label: str) -> float:
    m = re.search(re.escape(label) + r"\s*" + NUM, text)
    assert m, f"{label!r} not found in:\n{text}"
    return float(m.group(1))


def test_quickstart_ac8():
    out = run_example("quickstart.py")
    gamma = number_after(out, "closed-loop H-infinity norm")
    bound = number_after(out, "full-order optimum:")
    assert gamma <= 2.005 * (1 + 1e-3)  # HIFOO's published AC8 order-0 value (ACC 2008)
    assert abs(bound - 1.6165) <= 1e-3  # AC8 full-order optimum, also in COMPleib's tables
    assert gamma >= bound


def test_python_control_interop():
    out = run_example("python_control_interop.py")
    assert number_after(out, "relative difference hifoojax vs python-control:") < 1e-6
    g_hj = number_after(out, "hj.hinfnorm (hifoojax closed loop):")
    g_sweep = number_after(out, "frequency sweep (python-control loop):")
    bound = number_after(out, "full-order optimum (order 4):")
    assert g_sweep <= g_hj * (1 + 1e-8) and g_hj >= bound * (1 - 1e-6)
    assert "python-control interop: OK" in out


def test_structured_controller():
    out = run_example("structured_controller.py")
    assert out.count("unchanged") == 3  # Dk of REA2, Ak and Bk of the PI
    dec = number_after(out, "decentralized static gain (REA2):")
    pi = number_after(out, "PI controller (HE1):")
    # a structured controller cannot beat the full-order optimum (computed here, independently)
    assert dec >= hj.full_order_hinf(hj.compleib("REA2")).gamma * (1 - 1e-6)
    assert pi >= hj.full_order_hinf(hj.compleib("HE1")).gamma * (1 - 1e-6)
    assert "structured controllers: OK" in out


@pytest.mark.slow
def test_enns_sweep():
    """Order 1 only: order 2's gradient sampling costs ~2 min on a cold compilation cache, and the
    continuation 1 -> 2 on ENNS is already covered by tests/test_hifoo.py."""
    out = run_example("enns_sweep.py", "--orders", "1")
    rows = re.findall(r"^\s*(\d)\s+" + NUM + r"\s+" + NUM + r"\s+(equal \(4 digits\)|yes|no)", out, re.M)
    assert [int(r[0]) for r in rows] == [1]
    published = {1: 1.4256, 2: 1.2438}
    values = []
    for order, value, pub, verdict in rows:
        value, pub = float(value), float(pub)
        assert pub == published[int(order)]
        assert verdict == ("equal (4 digits)" if round(value, 4) == pub else ("yes" if value < pub else "no"))
        assert 1.1267 * (1 - 1e-4) <= value <= pub * 1.02  # above the full-order optimum, near HIFOO's value
        values.append(value)
    assert values == sorted(values, reverse=True)
    assert "ENNS sweep: OK" in out
