"""Compile time and run time of hifoo with XLA:CPU's fusion emitters on and off.

hifoojax compiles its programs with ``xla_cpu_use_fusion_emitters=False``
(``hifoojax._compiled.COMPILER_OPTIONS``); ``HIFOOJAX_FUSION_EMITTERS=1``
restores XLA's default.  For each plant and order this runs, in a fresh
process with an empty compilation cache, ``hj.hifoo(plant, order, nrand=10,
seed=0)`` twice (the first call compiles, the second is warm), and one jitted
value + gradient of the closed-loop H-infinity norm at the result (compile
time and warm time of one evaluation), once per setting, alternating.

    python bench/compile_options.py AC8:0 HE1:1 [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
import jax, numpy as np
import hifoojax as hj
from hifoojax._compiled import Program
name, order = sys.argv[1], int(sys.argv[2])
r1 = hj.hifoo(name, order, nrand=10, seed=0)
t = time.perf_counter(); r2 = hj.hifoo(name, order, nrand=10, seed=0); warm = time.perf_counter() - t
P = hj.compleib(name)
K = r2.controller
def f(K):
    return hj.hinf_info(*hj.closed_loop(P, K)).gamma
prog = Program(jax.value_and_grad(f))
t = time.perf_counter(); jax.block_until_ready(prog(K)); first = time.perf_counter() - t
reps = 200 if P.nx < 30 else 10
t = time.perf_counter()
for _ in range(reps):
    jax.block_until_ready(prog(K))
per_eval = (time.perf_counter() - t) / reps
print(json.dumps(dict(value=r1.value, same=r1.value == r2.value, evals=int(sum(s.evaluations for s in r1.starts)),
                      compile=r1.timings["compile"], run=r1.timings["run"], warm=warm,
                      vg_first=first, vg_ms=per_eval * 1e3)))
"""


def run(task: str, emitters: bool) -> dict:
    name, order = task.split(":")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, JAX_PLATFORMS="cpu", HIFOOJAX_CACHE_DIR=cache,
                   HIFOOJAX_FUSION_EMITTERS="1" if emitters else "0")
        p = subprocess.run([sys.executable, "-c", CHILD, name, order], capture_output=True, text=True, env=env)
    if p.returncode:
        raise RuntimeError(p.stderr[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tasks", nargs="+", help="PLANT:ORDER")
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    print(f"{'task':9s} {'emitters':8s} {'value':>10s} {'evals':>6s} {'compile s':>9s} {'run s':>6s} {'warm s':>6s} "
          f"{'vg 1st s':>8s} {'vg ms':>7s}")
    for task in a.tasks:
        for _ in range(a.repeats):
            for emitters in (True, False):
                r = run(task, emitters)
                print(f"{task:9s} {'on' if emitters else 'off':8s} {r['value']:10.6f} {r['evals']:6d} "
                      f"{r['compile']:9.1f} {r['run']:6.1f} {r['warm']:6.2f} {r['vg_first']:8.2f} {r['vg_ms']:7.3f}",
                      flush=True)


if __name__ == "__main__":
    main()
