"""Summarise evalmany.sh's JSON files: per checkpoint and terrain, successes per draw, totals, paired against OP."""
import json
import math
import sys
from collections import defaultdict
from pathlib import Path


def sign_test(a: int, b: int) -> float:
    """Two-sided exact sign test of a trials only A reached against b only B reached."""
    n, k = a + b, min(a, b)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


rows = defaultdict(list)
for f in sorted(Path(sys.argv[1]).glob("*.json")):
    name, terrain, seed = f.stem.rsplit("_", 2)
    d = json.loads(f.read_text())
    pol = [o == "success" for o in d["outcomes"]]
    op = [o == "success" for o in d["compare"]["outcomes"]]
    rows[(name, terrain)].append((int(seed), sum(pol), sum(op), sum(p and not q for p, q in zip(pol, op)), sum(q and not p for p, q in zip(pol, op)), len(pol)))
print("| checkpoint | terrain | draws | policy per draw | policy | OP | only policy / only OP | p |")
print("| --- | --- | ---: | --- | ---: | ---: | --- | ---: |")
for (name, terrain), r in sorted(rows.items()):
    r.sort(key=lambda x: (x[0] != 12345, x[0]))
    n = sum(x[5] for x in r)
    a, b = sum(x[3] for x in r), sum(x[4] for x in r)
    print(f"| {name} | {terrain} | {len(r)} | {', '.join(str(x[1]) for x in r)} | {sum(x[1] for x in r)}/{n} | {sum(x[2] for x in r)}/{n} | {a} / {b} | {sign_test(a, b):.2g} |")
