"""The SWAE encoder's memory layout on this machine: NCHW against channels-last (NHWC) weights.

    python benchmarks/encoder_layout.py [--device cpu] [--batches 128,512] [--threads 1,2] [--repeats 3] [--json PATH]

Times the env's inference copy of the shipped hmmwv encoder (BatchNorm folded, ``fused_for_inference``) on
random patches in both layouts, for each batch size and torch thread count, alternating the layouts
``--repeats`` times so that drifting clock speeds hit both, and reports the largest latent difference
between them. ``TerrainNavEnv.encoder_channels_last`` picks the layout from these figures (RESULTS.md).
Prints a table; ``--json`` also writes ``{device, cpu, precision, results: [{batch, threads, layout,
ms_per_batch (list), patches_per_s}], max_abs_latent_diff}``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _time_ms(fn, cuda: bool, min_time: float = 0.5) -> float:
    """Mean milliseconds per call of ``fn`` (each call synchronised when ``cuda``) after two warm-up calls,
    over at least ``min_time`` s."""
    import torch

    def call():
        fn()
        if cuda:
            torch.cuda.synchronize()

    call()
    call()
    n, t0 = 0, time.perf_counter()
    while True:
        call()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_time and n >= 3:
            return 1e3 * dt / n


def _env_steps(args, threads: int, nchw, nhwc) -> list:
    """ms per ``TerrainNavEnv.step`` (simulator, reward, resets, patch, encoder) with each layout's encoder
    swapped in, alternated ``args.repeats`` times."""
    import torch

    from vwarp.env.nav_env import TerrainNavEnv

    torch.set_num_threads(threads)
    env = TerrainNavEnv(args.env_envs, preset="hmmwv", device=args.device, encoder_precision="bf16" if args.bf16 else "fp32", seed=0)
    act = torch.zeros(args.env_envs, 2, device=env.device)
    act[:, 1] = 1.0
    times = {"nchw": [], "nhwc": []}
    for _ in range(args.repeats):
        for name, model in (("nchw", nchw), ("nhwc", nhwc)):
            env._inference_encoder = model  # the env's own copy is one of these two layouts
            times[name].append(_time_ms(lambda: env.step(act), env.device.type == "cuda", min_time=2.0))
    return [dict(envs=args.env_envs, threads=threads, layout=k, ms_per_step=[round(v, 1) for v in ms]) for k, ms in times.items()]


def main(argv=None) -> int:
    import torch

    from vwarp.encoders.swae import encode, fused_for_inference, load_pretrained

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", default="128,512", help="patches per call, comma-separated (128: the CPU default's envs)")
    ap.add_argument("--threads", default=None, help="torch thread counts, comma-separated (default: 1 and all cores)")
    ap.add_argument("--repeats", type=int, default=3, help="alternations of the two layouts")
    ap.add_argument("--bf16", action="store_true", help="time under bf16 autocast instead of fp32")
    ap.add_argument("--env-envs", type=int, default=128, help="also time a whole TerrainNavEnv step (hmmwv, straight-ahead actions) of this many envs in both layouts (0: skip)")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    batches = [int(b) for b in args.batches.split(",")]
    threads = [int(t) for t in args.threads.split(",")] if args.threads else sorted({1, torch.get_num_threads()})
    if any(b < 1 for b in batches) or any(t < 1 for t in threads):
        ap.error("--batches and --threads must be positive")

    nchw = fused_for_inference(load_pretrained("hmmwv")).to(args.device)
    nhwc = fused_for_inference(load_pretrained("hmmwv")).to(args.device).to(memory_format=torch.channels_last)
    gen = torch.Generator().manual_seed(0)
    results, max_diff = [], 0.0
    for b in batches:
        x = (torch.rand(b, 1, 64, 64, generator=gen) * 2 - 1).to(args.device)
        max_diff = max(max_diff, float((encode(nchw, x, bf16=args.bf16) - encode(nhwc, x, bf16=args.bf16)).abs().max()))
        for t in threads:
            torch.set_num_threads(t)
            times = {"nchw": [], "nhwc": []}
            for _ in range(args.repeats):
                for name, model in (("nchw", nchw), ("nhwc", nhwc)):
                    times[name].append(_time_ms(lambda model=model: encode(model, x, bf16=args.bf16), x.is_cuda))
            for name, ms in times.items():
                mean = sum(ms) / len(ms)
                results.append(dict(batch=b, threads=t, layout=name, ms_per_batch=[round(v, 2) for v in ms], patches_per_s=round(1e3 * b / mean, 1)))
                print(f"batch {b:5d} threads {t}: {name} {', '.join(f'{v:.1f}' for v in ms)} ms per batch", file=sys.stderr, flush=True)

    env_results = _env_steps(args, threads[-1], nchw, nhwc) if args.env_envs > 0 else []
    out = dict(device=args.device, cpu=_cpu_name(), torch=torch.__version__, precision="bf16" if args.bf16 else "fp32", results=results, env_step=env_results, max_abs_latent_diff=max_diff)
    print(f"\n{out['cpu']}, {out['precision']}, torch {out['torch']}")
    print("| patches | threads | NCHW ms (mean) | NHWC ms (mean) | NHWC speed-up |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for b in batches:
        for t in threads:
            r = {x["layout"]: x for x in results if x["batch"] == b and x["threads"] == t}
            a, c = (sum(r[k]["ms_per_batch"]) / len(r[k]["ms_per_batch"]) for k in ("nchw", "nhwc"))
            print(f"| {b} | {t} | {a:.1f} | {c:.1f} | {a / c:.2f}x |")
    for r in env_results:
        print(f"env step, {r['envs']} envs, {r['threads']} threads, {r['layout']}: {', '.join(f'{v:.1f}' for v in r['ms_per_step'])} ms")
    print(f"largest latent difference between the layouts: {max_diff:.2e}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
