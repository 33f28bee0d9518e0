"""The fast forward path: all substeps of a control step for one vehicle per thread (no adjoint).

A module of its own because it is compiled with ``max_unroll=1``: Warp unrolls constant-bound loops of
up to ``max_unroll`` (default 16) iterations, and the unrolled wheel loop (4 wheels x 7 rim rays, each
ray with its 4-segment march) gives one straight-line body so large that on sm_90 the kernel needs 255
registers *and a 6,544-byte stack frame per thread* (832 B of spills; ptxas 13.0). Without unrolling
it needs 205 registers, a 176-byte stack frame and no spills (the same ptxas). The loops compute the
same thing either way (the CPU results are bit-identical; the CPU speed is unchanged within noise).
The differentiable :data:`vwarp.vehicle.differentiable.substep_kernel` keeps Warp's default (its adjoint
relies on the unrolled loops).

Inspect the register and stack use without a GPU (needs ``ptxas`` of a CUDA toolkit on PATH)::

    python benchmarks/kernel_resources.py
"""

from __future__ import annotations

import warp as wp

from ..terrain.device import TerrainData
from .kernels import ControlArrays, ModelArrays, StateArrays, VehicleConst, load_vars, store_vars, substep

wp.set_module_options({"max_unroll": 1})


def _step_fused(
    vc: VehicleConst, t: TerrainData, model: ModelArrays, control: ControlArrays, state_in: StateArrays, state_out: StateArrays
):
    """All ``vc.num_substeps`` substeps of one control step; one vehicle per thread (forward only)."""
    e = wp.tid()
    v = load_vars(state_in, e)
    w = model.level_weight[e]
    ms = model.mass_scale[e]
    fs = model.friction_scale[e]
    mo = model.motor_scale[e]
    sp = control.speed[e]
    st = control.steer[e]
    for _k in range(vc.num_substeps):
        v = substep(vc, t, w, ms, fs, mo, v, sp, st)
    store_vars(state_out, e, v)


#: register caps (``__maxnreg__``) offered for the CUDA build; 0 = the compiler's choice (205 on sm_90)
REGISTER_CAPS = (0, 168, 128, 96)

#: the fused kernel per register cap; identical code, only the CUDA register allocation differs. The
#: capped variants live in modules of their own, so they are compiled only when used.
FUSED_KERNELS = {
    cap: wp.kernel(
        _step_fused,
        enable_backward=False,
        name=f"step_fused_kernel_r{cap}",
        cuda_max_registers=cap or None,
        **({} if cap == 0 else dict(module="unique", module_options={"max_unroll": 1})),
    )
    for cap in REGISTER_CAPS
}

#: the default fused kernel (compiler's register choice)
step_fused_kernel = FUSED_KERNELS[0]

#: the register cap a CUDA :class:`~vwarp.vehicle.Simulator` uses unless told otherwise. Measured on an
#: H100 at 65,536 envs (``gpu_lease.py --sections sim_variants``, 2026-12-14): caps 0 / 168 / 128 / 96 gave
#: 4.31 / 4.23 / 5.27 / 4.86 M env-steps/s (hmmwv) and 4.05 / 3.96 / 5.09 / 4.70 M (v4w), with final
#: states bit-identical to cap 0; block size 64-256 changed nothing. The CPU ignores register caps and
#: keeps cap 0 (no extra module to compile).
CUDA_DEFAULT_REGISTER_CAP = 128


def ptxas_report(arch: int = 90, register_cap: int = 0) -> str:
    """Compile this module ahead of time to PTX for ``sm_<arch>`` and return ``ptxas -v``'s resource lines
    for the fused kernel with ``register_cap`` (one of :data:`REGISTER_CAPS`): registers, stack frame,
    spills. Needs ``ptxas`` on PATH; no GPU."""
    import re
    import subprocess
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp())
    ptx = wp.compile_aot_module(FUSED_KERNELS[register_cap].module, arch=arch, use_ptx=True, module_dir=str(d))[0]
    src = Path(ptx).read_bytes().replace(b"\x00", b"")
    # NVRTC may emit a newer PTX ISA than the local ptxas reads; the kernel uses nothing newer than 9.0
    src = re.sub(rb"^\.version 9\.\d+", b".version 9.0", src, flags=re.M)
    (d / "k.ptx").write_bytes(src + b"\n")
    r = subprocess.run(["ptxas", f"-arch=sm_{arch}", "-v", str(d / "k.ptx"), "-o", str(d / "k.cubin")], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ptxas failed: {r.stderr.strip()[:500]}")
    lines = r.stderr.splitlines()
    out = [ln.strip() for i, ln in enumerate(lines) if f"step_fused_kernel_r{register_cap}_" in "".join(lines[max(0, i - 2) : i + 1]) and ("stack frame" in ln or "registers" in ln)]
    return "\n".join(out)


