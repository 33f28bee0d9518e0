"""The fast forward path: all substeps of a control step for one vehicle per thread (no adjoint).

A module of its own because it is compiled with ``max_unroll=1``: Warp unrolls constant-bound loops of
up to ``max_unroll`` (default 16) iterations, and the unrolled wheel loop (4 wheels x 7 rim rays, each
ray with its 4-segment march) gives one straight-line body so large that on sm_90 the kernel needs 255
registers *and a 6,544-byte stack frame per thread* (832 B of spills; ptxas 13.0). Without unrolling
it needed 205 registers, a 176-byte stack frame and no spills (the same ptxas; 218 / 144 B / none in session 28, 222 / 144 B / none with session 29's quad lookups). The loops compute the
same thing either way (the CPU results are bit-identical; the CPU speed is unchanged within noise).
The differentiable :data:`vwarp.vehicle.differentiable.substep_kernel` keeps Warp's default (its adjoint
relies on the unrolled loops).

Inspect the register and stack use without a GPU (needs ``ptxas`` of a CUDA toolkit on PATH)::

    python benchmarks/kernel_resources.py
"""

from __future__ import annotations

import functools

import warp as wp

from ..terrain.device import TerrainData
from .kernels import RAY_CAST_FUNCS, SUBSTEPS, ControlArrays, ModelArrays, StateArrays, VehicleConst, load_vars, store_vars

#: the module options of every fused kernel: no loop unrolling (above), and on CUDA fast math (``--use_fast_math``:
#: approximate division, square root, sin and cos, denormals flushed to zero; errors of a few ulp). Fast math drops the
#: slow paths that IEEE division and sin/cos put inline, 28 % of the kernel's code (81.5 -> 58.6 kB on sm_90): +65 %
#: env-steps/s on an H200 (benchmarks/RESULTS.md, "GPU lease 14"), whose instruction fetch bounds the step. Warp's CPU
#: compile ignores the option, so the CPU results are unchanged; the differentiable module keeps IEEE arithmetic.
FUSED_MODULE_OPTIONS = {"max_unroll": 1, "fast_math": True}

wp.set_module_options(FUSED_MODULE_OPTIONS)


def _make_step_fused(substep_func, ordered: bool = False):
    """The fused kernel's function with ``substep_func`` as its substep: thread ``i`` steps env ``i``, or with
    ``ordered`` env ``order[i]`` (its last argument, a permutation of the envs). The body is written out in the kernel
    itself: moved into a ``@wp.func`` of its own, the kernel took 40 more bytes of stack and spills on sm_90."""
    if ordered:

        def _step_fused_ordered(
            vc: VehicleConst,
            t: TerrainData,
            model: ModelArrays,
            control: ControlArrays,
            state_in: StateArrays,
            state_out: StateArrays,
            order: wp.array(dtype=wp.int32),
        ):
            """All ``vc.num_substeps`` substeps of one control step of env ``order[tid]`` (forward only)."""
            e = order[wp.tid()]
            v = load_vars(state_in, e)
            w = model.level_weight[e]
            ms = model.mass_scale[e]
            fs = model.friction_scale[e]
            mo = model.motor_scale[e]
            sp = control.speed[e]
            st = control.steer[e]
            for _k in range(vc.num_substeps):
                v = substep_func(vc, t, w, ms, fs, mo, v, sp, st)
            store_vars(state_out, e, v)

        return _step_fused_ordered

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
            v = substep_func(vc, t, w, ms, fs, mo, v, sp, st)
        store_vars(state_out, e, v)

    return _step_fused


#: register caps (``__maxnreg__``) offered for the CUDA build; 0 = the compiler's choice (222 on sm_90)
REGISTER_CAPS = (0, 168, 128, 96)

#: the substep per terrain ray cast offered for the fused kernel: ``"march"``
#: (:func:`~vwarp.vehicle.kernels.ray_cast_terrain`, each height lookup waiting for the one before),
#: ``"batched"`` (:func:`~vwarp.vehicle.kernels.ray_cast_terrain_batched`: two batches of independent
#: lookups) and ``"culled_first"`` (:func:`~vwarp.vehicle.kernels.ray_cast_terrain_culled_first`: the terrain's
#: block bound and the end point first, then the inner points in one batch). The states are bit-identical; only the order and
#: number of memory reads differ. On an H200 the march is the fastest: batched -25 % (lease 5), culled_first -23 to -26 %
#: (lease 11), both measured against the march of that time, which still read the block bound (benchmarks/RESULTS.md).
RAY_CASTS = tuple(RAY_CAST_FUNCS)


def _fused_name(cap: int, ray_cast: str, chassis_groups: bool) -> str:
    return f"step_fused_kernel_r{cap}" + ("" if ray_cast == "march" else f"_{ray_cast}") + ("" if chassis_groups else "_per_ray")


def _fused_kernel(cap: int, ray_cast: str, chassis_groups: bool):
    name = _fused_name(cap, ray_cast, chassis_groups)
    # the CPU's kernel (cap 0, march, groups) lives in this module; each other variant in a module of its own,
    # compiled only where it is launched
    own_module = (cap, ray_cast, chassis_groups) != (0, "march", True)
    return wp.kernel(
        _make_step_fused(SUBSTEPS[(ray_cast, chassis_groups)]),
        enable_backward=False,
        name=name,
        cuda_max_registers=cap or None,
        **(dict(module="unique", module_options=FUSED_MODULE_OPTIONS) if own_module else {}),
    )


#: the fused kernel per (register cap, ray cast, chassis groups); identical results, only the CUDA register
#: allocation, the order of memory reads and the chassis rays' culling differ. All but the CPU's (cap 0, march,
#: groups) live in modules of their own, so they are compiled only when used.
FUSED_KERNELS = {(cap, rc, g): _fused_kernel(cap, rc, g) for cap in REGISTER_CAPS for rc in RAY_CASTS for g in (True, False)}

@functools.cache
def ordered_fused_kernel(cap: int, ray_cast: str, chassis_groups: bool):
    """The fused kernel of ``FUSED_KERNELS[(cap, ray_cast, chassis_groups)]`` whose thread ``i`` steps env ``order[i]``
    (its last argument: an int32 permutation of the envs, e.g. sorted by :data:`~vwarp.vehicle.kernels.spatial_key_kernel`).
    Each env's state is computed exactly as by the plain kernel; only which thread computes it differs. Built on first
    use, in a module of its own."""
    return wp.kernel(
        _make_step_fused(SUBSTEPS[(ray_cast, chassis_groups)], ordered=True),
        enable_backward=False,
        name=_fused_name(cap, ray_cast, chassis_groups) + "_ordered",
        cuda_max_registers=cap or None,
        module="unique",
        module_options=FUSED_MODULE_OPTIONS,
    )


#: the CPU's fused kernel (compiler's register choice, chassis rays culled in groups)
step_fused_kernel = FUSED_KERNELS[(0, "march", True)]

#: the register cap a CUDA :class:`~vwarp.vehicle.Simulator` uses unless told otherwise. Measured on an
#: H100 at 65,536 envs (``gpu_lease.py --sections sim_variants``, 2026-12-14): caps 0 / 168 / 128 / 96 gave
#: 4.31 / 4.23 / 5.27 / 4.86 M env-steps/s (hmmwv) and 4.05 / 3.96 / 5.09 / 4.70 M (v4w), with final
#: states bit-identical to cap 0; block size 64-256 changed nothing. With fast math and less code (lease 14, H200):
#: caps 0 / 96 / 128 gave 5.80 / 5.63 / 6.22 M (hmmwv), so 128 stays. The CPU ignores register caps and
#: keeps cap 0 (no extra module to compile).
CUDA_DEFAULT_REGISTER_CAP = 128


def ptxas_report(arch: int = 90, register_cap: int = 0, ray_cast: str = "march", chassis_groups: bool = False) -> str:
    """Compile the fused kernel with ``register_cap`` (one of :data:`REGISTER_CAPS`), ``ray_cast`` (one of
    :data:`RAY_CASTS`) and ``chassis_groups`` (default: per ray, as CUDA runs it) ahead of time to PTX for
    ``sm_<arch>`` and return ``ptxas -v``'s resource lines: registers, stack frame, spills. Needs ``ptxas`` on PATH;
    no GPU."""
    import re
    import subprocess
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp())
    ptx = wp.compile_aot_module(FUSED_KERNELS[(register_cap, ray_cast, chassis_groups)].module, arch=arch, use_ptx=True, module_dir=str(d))[0]
    src = Path(ptx).read_bytes().replace(b"\x00", b"")
    # NVRTC may emit a newer PTX ISA than the local ptxas reads; the kernel uses nothing newer than 9.0
    src = re.sub(rb"^\.version 9\.\d+", b".version 9.0", src, flags=re.M)
    (d / "k.ptx").write_bytes(src + b"\n")
    r = subprocess.run(["ptxas", f"-arch=sm_{arch}", "-v", str(d / "k.ptx"), "-o", str(d / "k.cubin")], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ptxas failed: {r.stderr.strip()[:500]}")
    lines = r.stderr.splitlines()
    out = [ln.strip() for i, ln in enumerate(lines) if _fused_name(register_cap, ray_cast, chassis_groups) + "_" in "".join(lines[max(0, i - 2) : i + 1]) and ("stack frame" in ln or "registers" in ln)]
    return "\n".join(out)


