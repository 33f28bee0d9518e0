"""Lease 10's table from the CPU evaluations (run from the repository root after evalall.sh)."""
import json
from math import comb
from pathlib import Path

L = Path("benchmarks/results/h200_lease10")
E = L / "eval_cpu"
RUNS = ("t8s", "t8s1", "t8", "t16s", "s")


def sign(a, b):
    n, k = a + b, min(a, b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n) if n else 1.0


def load(name):
    f = E / name
    return json.loads(f.read_text()) if f.is_file() else None


op = load("op_test.json")
opv = load("op_val.json")
print("OP test", op and op["successes"], "val", opv and opv["successes"])
for r in RUNS:
    s1 = json.loads((L / "call1" / r / "summary.json").read_text())
    s2 = json.loads((L / "call2" / r / "summary.json").read_text())
    c1, c2, c2v, best = load(f"call1_{r}_test.json"), load(f"call2_{r}_test.json"), load(f"call2_{r}_val.json"), load(f"best_{r}_test.json")
    a = b = 0
    if c2 and op:
        for x, y in zip(c2["outcomes"], op["outcomes"]):
            a += x == "success" and y != "success"
            b += y == "success" and x != "success"
    print(f"{r:5s} {s1['env_steps'] / 1e6:5.1f} M test {c1 and c1['successes']} (GPU {s1['test']['policy']['successes']}) | "
          f"{s2['env_steps'] / 1e6:5.1f} M test {c2 and c2['successes']} (GPU {s2['test']['policy']['successes']}) val {c2v and c2v['successes']} | "
          f"vs OP only policy {a} only OP {b} p={sign(a, b):.3f} | val-best it {s2.get('best', {}).get('iteration')} test {best and best['successes']}")
