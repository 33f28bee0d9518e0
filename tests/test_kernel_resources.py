"""The fused vehicle kernel compiles for sm_90 without a large stack frame (local-memory spills).

Needs ptxas (a CUDA toolkit) on PATH, no GPU; skipped otherwise. With Warp's default loop unrolling the
kernel had a 6,544-byte stack frame and 832 bytes of spills (255 registers) on sm_90; without it, 176 bytes and
no spills until session 15, 184 bytes and 16 bytes of spills with the tyres' sidewall rays inside the wheel loop,
144 bytes and no spills since session 28 (sidewalls after it, fast math; ptxas 13).
"""

import shutil

import pytest


@pytest.mark.skipif(shutil.which("ptxas") is None, reason="ptxas (CUDA toolkit) not on PATH")
def test_fused_kernel_has_a_small_stack_frame_on_sm90():
    import re

    from vwarp.vehicle.fused import ptxas_report

    rep = ptxas_report(90)
    stack = int(re.search(r"(\d+) bytes stack frame", rep).group(1))
    spills = int(re.search(r"(\d+) bytes spill stores", rep).group(1))
    assert stack <= 512 and spills <= 64, rep


@pytest.mark.skipif(shutil.which("ptxas") is None, reason="ptxas (CUDA toolkit) not on PATH")
def test_register_caps_are_applied_on_sm90():
    import re

    from vwarp.vehicle.fused import REGISTER_CAPS, ptxas_report

    for cap in REGISTER_CAPS[1:]:
        regs = int(re.search(r"Used (\d+) registers", ptxas_report(90, cap)).group(1))
        assert regs <= cap, (cap, regs)
