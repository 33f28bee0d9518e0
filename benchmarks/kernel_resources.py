"""Registers, stack frame and spills of the fused vehicle kernel on a CUDA architecture, without a GPU.

    python benchmarks/kernel_resources.py [--arch 90] [--register-cap 0] [--ray-cast march|batched] [--json]

Compiles :mod:`vwarp.vehicle.fused` ahead of time to PTX (Warp's NVRTC) and runs ``ptxas -v`` on it.
Needs ``ptxas`` (CUDA toolkit) on PATH. Large stack frames mean local-memory traffic on the GPU.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--register-cap", type=int, default=0, help="one of vwarp.vehicle.fused.REGISTER_CAPS (0: the compiler's choice)")
    ap.add_argument("--ray-cast", default="march", help="one of vwarp.vehicle.fused.RAY_CASTS")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    wp.init()
    from vwarp.vehicle.fused import FUSED_KERNELS, RAY_CASTS, REGISTER_CAPS, ptxas_report

    if args.register_cap not in REGISTER_CAPS:
        ap.error(f"--register-cap must be one of {REGISTER_CAPS}")
    if args.ray_cast not in RAY_CASTS:
        ap.error(f"--ray-cast must be one of {', '.join(RAY_CASTS)}")
    rep = ptxas_report(args.arch, args.register_cap, args.ray_cast)
    nums = dict(
        registers=int(re.search(r"Used (\d+) registers", rep).group(1)),
        stack_frame_bytes=int(re.search(r"(\d+) bytes stack frame", rep).group(1)),
        spill_store_bytes=int(re.search(r"(\d+) bytes spill stores", rep).group(1)),
    )
    print(json.dumps(dict(arch=f"sm_{args.arch}", kernel=FUSED_KERNELS[(args.register_cap, args.ray_cast, False)].key, register_cap=args.register_cap, ray_cast=args.ray_cast, **nums)) if args.json else rep)
    return 0


if __name__ == "__main__":
    sys.exit(main())
