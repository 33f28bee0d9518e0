"""Outcome counts per substep and agreement of each trial's outcome with the 1 ms run (run.py's JSON files)."""
import collections
import json
from pathlib import Path

here = Path(__file__).parent
runs = {p.stem[2:]: json.loads(p.read_text()) for p in sorted(here.glob("dt*.json"))}
for spec in ("test", "train:30", "train:40"):
    ref = runs["0.001"][spec]["outcomes"]
    for dt, r in runs.items():
        o = r[spec]["outcomes"]
        c = collections.Counter(o)
        agree = sum(a == b for a, b in zip(o, ref)) / len(o)
        print(f"{spec:9s} {float(dt) * 1e3:4g} ms  success {c['success']:3d}  flipped {c['flipped']:3d}  timeout {c['timeout']:3d}  off {c['out_of_map']}  same outcome as 1 ms {agree:.3f}  wall {r[spec]['wall']:.1f} s")
