"""full_order_hinf over every bundled COMPleib plant up to a size: one JSON line per plant.

    python bench/fullorder_scan.py OUT.jsonl MAX_STATES

Each record: method, gamma, achieved (certified norm of the formed controller), lower bound, whether the
exact singular limit applied, whether the balanced plant was used, wall time, and problems found (a gamma
above the achieved norm, a lower bound above gamma, no verified controller) or the error raised.
"""
import numpy as np, hifoojax as hj, time, json, warnings, sys
warnings.filterwarnings("ignore")
from hifoojax.synthesis.fullorder import full_order_hinf
out=open(sys.argv[1],'w')
for name in hj.compleib_names():
    p=hj.compleib(name)
    if p.nx>int(sys.argv[2]): continue
    t=time.perf_counter()
    try:
        r=full_order_hinf(p)
        rec=dict(plant=name, nx=p.nx, method=r.method, gamma=r.gamma, achieved=r.achieved, lower=r.lower_bound,
                 exact='singular_limit' in r.info, balanced=r.info.get('balanced'), time=round(time.perf_counter()-t,2))
        bad=[]
        if not (r.lower_bound <= r.gamma*(1+1e-6)): bad.append('lower>gamma')
        if np.isfinite(r.achieved) and not (r.gamma <= r.achieved*(1+1e-6)): bad.append('gamma>achieved')
        if not np.isfinite(r.achieved): bad.append('no verified controller')
        rec['problems']=bad
    except Exception as e:
        rec=dict(plant=name, nx=p.nx, error=f"{type(e).__name__}: {e}"[:300], time=round(time.perf_counter()-t,2))
    out.write(json.dumps(rec)+"\n"); out.flush()
    print(rec, flush=True)
