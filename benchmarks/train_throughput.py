"""Training throughput: env-steps/s of rollout collection alone and of whole PPO iterations, with the
split of an iteration's time into phases, over env counts and configuration variants.

    python benchmarks/train_throughput.py [--envs 1024,4096,16384,65536] [--preset hmmwv] [--device cuda:0]
        [--variants baseline,tuned] [--iterations 3] [--steps-per-env 32] [--json] [--out FILE] [--quick]

Per (variant, envs) the script builds exactly what ``python -m vwarp.train`` builds (:func:`vwarp.train.build`),
runs one warm-up iteration (kernel compilation, cuDNN autotuning), then measures

* ``rollout_env_steps_per_s``: the rsl-rl rollout loop alone (policy act -> env step -> storage), no update;
* ``train_env_steps_per_s``: whole training iterations through rsl-rl's ``OnPolicyRunner.learn``
  (rollout, GAE, level scores and sampler update, PPO update), i.e. what a training run sees;
* ``phases``: seconds per iteration of each phase, from one more iteration in which every phase is
  followed by a device synchronisation (so the split is exact but that iteration is slower; it is not
  used for the throughput figures).

Variants (each a change measured against ``baseline`` in the same run):

* ``baseline``: the observation TensorDict also carries the 64 x 64 patch (stored by rsl-rl at every
  step), the SWAE encoder in fp32, rsl-rl's per-step NaN check;
* ``no_patch_storage``: training's default: only the ``"policy"`` group is returned and stored;
* ``bf16``: ``no_patch_storage`` + the encoder under bf16 autocast;
* ``tuned``: ``bf16`` + no per-step NaN check (its syncs);
* ``baseline_one_warp_thread`` (CPU): ``baseline`` with the simulator and the patch cutter on one thread
  (before ``cpu_threads``; the default cuts their envs into as many shards as torch has threads).

The env runs the SWAE through an inference copy with BatchNorm folded into the convolutions
(:func:`vwarp.encoders.swae.fused_for_inference`), under bf16 with its weights channels-last (NHWC), in
every variant above. Encoder variants of ``tuned``:

* ``tuned_unfused``: the encoder as loaded (Conv, BatchNorm, LeakyReLU, NCHW): the state before both;
* ``tuned_nchw``: folded, weights in the default (NCHW) memory format: the state before channels-last;
* ``tuned_compiled``: the folded encoder through ``torch.compile`` (mode ``max-autotune-no-cudagraphs``;
  its compilation falls in the warm-up iteration).

``tuned_ordered`` is ``tuned`` with the simulator's ``spatial_order`` on (the envs sorted by level and position before
each fused step; the same states). ``tuned_patch_rows`` is ``tuned`` with the patch cutter's threads per patch row, as
before session 30 (the default on a GPU is per column: coalesced stores; the same patches).

``--json`` prints ``{"device", "preset", "results": [{variant, envs, rollout_env_steps_per_s,
train_env_steps_per_s, ...}], "phases": {"<variant>/<envs>": {phase: s}}}``; ``--out`` also writes it to a file.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

VARIANTS = {
    "baseline": dict(patch_obs=True, encoder_precision="fp32", check_for_nan=True),
    "baseline_one_warp_thread": dict(patch_obs=True, encoder_precision="fp32", check_for_nan=True, cpu_threads=1),
    "no_patch_storage": dict(patch_obs=False, encoder_precision="fp32", check_for_nan=True),
    "bf16": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=True),
    "tuned": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False),
    "tuned_unfused": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False, encoder="unfused"),
    "tuned_nchw": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False, encoder="nchw"),
    "tuned_compiled": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False, encoder="compiled"),
    "tuned_ordered": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False, spatial_order=True),
    "tuned_patch_rows": dict(patch_obs=False, encoder_precision="bf16", check_for_nan=False, patch_by_column=False),
}


def _swap_encoder(env, kind: str) -> None:
    """Replace the env's inference encoder by the variant ``kind`` (see the module docstring)."""
    import torch

    if kind == "unfused":
        env._inference_encoder = env.encoder
    elif kind == "nchw":
        env._inference_encoder = env._inference_encoder.to(memory_format=torch.contiguous_format)
    elif kind == "compiled":
        fused = env._inference_encoder
        compiled = torch.compile(fused, mode="max-autotune-no-cudagraphs")
        compiled.latent_dim = fused.latent_dim
        env._inference_encoder = compiled
    elif kind != "fused":
        raise ValueError(f"unknown encoder variant {kind!r}")


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        import torch
        import warp as wp

        wp.synchronize_device(device)
        torch.cuda.synchronize(device)


class PhaseTimer:
    """Wraps methods of objects so that each call adds its synchronised *self* time (minus the time of timed
    calls nested inside it) to a named phase."""

    def __init__(self, device: str):
        self.device = device
        self.totals: dict[str, float] = {}
        self.enabled = False
        self._stack: list[float] = []  # per open call: time of the timed calls nested in it
        self._undo = []

    def wrap(self, obj, attr: str, phase: str) -> None:
        fn = getattr(obj, attr)

        def timed(*a, **k):
            if not self.enabled:
                return fn(*a, **k)
            _sync(self.device)
            t = time.perf_counter()
            self._stack.append(0.0)
            try:
                out = fn(*a, **k)
                _sync(self.device)
            finally:
                nested = self._stack.pop()
                dt = time.perf_counter() - t
                self.totals[phase] = self.totals.get(phase, 0.0) + dt - nested
                if self._stack:
                    self._stack[-1] += dt
            return out

        had = attr in vars(obj)
        setattr(obj, attr, timed)
        self._undo.append((obj, attr, had, fn))

    def unwrap(self) -> None:
        for obj, attr, had, fn in reversed(self._undo):
            if had:
                setattr(obj, attr, fn)
            else:
                delattr(obj, attr)
        self._undo.clear()


def rollout(runner, env, steps: int) -> None:
    """rsl-rl's rollout loop (``OnPolicyRunner.learn`` of rsl-rl 6.1 without the returns and the update):
    act, step, the optional NaN/Inf check (raised at the end, as rsl-rl does), storage and logger
    bookkeeping. The storage is cleared after."""
    import torch

    from rsl_rl.utils import find_nonfinite, raise_if_nonfinite

    alg, check = runner.alg, runner.cfg.get("check_for_nan", True)
    obs = env.get_observations()
    nonfinite: dict = {}
    with torch.inference_mode():
        for _ in range(steps):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            if check:
                for source, flag in find_nonfinite(obs, rewards, dones, extras).items():
                    nonfinite[source] = nonfinite[source] | flag if source in nonfinite else flag
            step_dict = alg.process_env_step(obs, rewards, dones, extras)
            runner.logger.process_env_step(dones, extras, step_dict)
        alg.storage.clear()
        alg._step = 0
        raise_if_nonfinite(nonfinite)


def measure(variant: str, num_envs: int, preset: str, device: str, iterations: int, steps_per_env: int) -> tuple[dict, dict]:
    """(result row, phases in s per iteration) of one variant at one env count."""
    from vwarp import train

    v = VARIANTS[variant]
    # PPO's update as `python -m vwarp.train` picks it for the device (16 x 10 on the CPU, 4 x 5 on CUDA)
    mini_batches, epochs = train.default_ppo_update(device)
    settings = train.TrainSettings(preset=preset, num_envs=num_envs, steps_per_env=steps_per_env, device=device,
                                   encoder_precision=v["encoder_precision"], check_for_nan=v["check_for_nan"],
                                   num_mini_batches=mini_batches, num_learning_epochs=epochs)
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink):
        env, runner = train.build(settings, None, patch_obs=v["patch_obs"])
    if env.encoder is not None:
        _swap_encoder(env, v.get("encoder", "fused"))
    if "cpu_threads" in v:  # CPU: the simulator's and patch cutter's Warp threads (default: torch's count)
        env.sim.cpu_threads = env.patches.cpu_threads = v["cpu_threads"]
    if v.get("spatial_order"):  # the simulator sorts the envs by level and position before each step (same states)
        env.sim.spatial_order = True
    if "patch_by_column" in v:  # the patch cutter's loop order (the same patches)
        env.patches.by_column = v["patch_by_column"]
    with contextlib.redirect_stdout(sink):
        runner.learn(num_learning_iterations=1)  # warm-up: compilation, autotuning, allocator
    steps_per_iter = num_envs * steps_per_env

    _sync(device)
    t = time.perf_counter()
    for _ in range(iterations):
        rollout(runner, env, steps_per_env)
    _sync(device)
    rollout_s = (time.perf_counter() - t) / iterations

    _sync(device)
    t = time.perf_counter()
    with contextlib.redirect_stdout(sink):
        runner.learn(num_learning_iterations=iterations)
    _sync(device)
    train_s = (time.perf_counter() - t) / iterations

    timer = PhaseTimer(device)
    timer.wrap(runner.alg, "act", "policy_act")
    timer.wrap(runner.alg, "process_env_step", "storage_and_scores_bookkeeping")
    timer.wrap(runner.alg, "compute_returns", "gae_scores_sampler_update")
    timer.wrap(runner.alg, "update", "ppo_update")
    timer.wrap(env, "step", "env_other")  # self time: action copies, episode statistics, torch glue
    timer.wrap(env.sim, "step", "env_sim")
    timer.wrap(env, "_evaluate_step", "env_reward")
    timer.wrap(env, "_reset_where", "env_reset")
    timer.wrap(env, "_observe_scalars", "env_observe_scalars")
    timer.wrap(env, "_observe", "env_patch")  # self time: the patch kernels
    if env.encoder is not None:
        timer.wrap(env._inference_encoder, "forward", "env_encoder")
    timer.enabled = True
    _sync(device)
    t = time.perf_counter()
    with contextlib.redirect_stdout(sink):
        runner.learn(num_learning_iterations=1)
    _sync(device)
    total = time.perf_counter() - t
    phases = dict(timer.totals)
    phases["runner_other"] = total - sum(phases.values())  # rsl-rl's loop, NaN checks, logging
    phases["iteration_synchronised"] = total
    timer.unwrap()
    row = dict(variant=variant, envs=num_envs, steps_per_env=steps_per_env, iterations=iterations,
               rollout_env_steps_per_s=steps_per_iter / rollout_s, train_env_steps_per_s=steps_per_iter / train_s,
               rollout_s_per_iteration=rollout_s, train_s_per_iteration=train_s, **{k: v[k] for k in v if k != "encoder"}, encoder=v.get("encoder", "fused"))
    del env, runner
    return row, phases


def work_per_env_step(preset: str, steps_per_env: int, epochs: int = 5) -> dict:
    """FLOPs and storage bytes per env-step of training, counted with torch's FLOP counter on the CPU.

    encoder: one patch through the SWAE encoder (forward). policy_rollout: actor + critic forward once.
    ppo_update: actor + critic forward and backward (~3x forward) for each of ``epochs`` passes.
    storage_bytes: what rsl-rl stores per env-step with and without the patch group (float32).
    """
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from vwarp.encoders.swae import SWAEEncoder
    from vwarp.learn.policy import PaperNet

    def flops(fn) -> int:
        with FlopCounterMode(display=False) as fc:
            fn()
        return int(fc.get_total_flops())

    enc = SWAEEncoder().eval()
    x = torch.zeros(1, 1, 64, 64)
    with torch.no_grad():
        f_enc = flops(lambda: enc(x))
    actor, critic = PaperNet(66, 2), PaperNet(66, 1)
    o = torch.zeros(1, 66)
    with torch.no_grad():
        f_pol = flops(lambda: (actor(o), critic(o)))

    def fwd_bwd():
        (actor(o).sum() + critic(o).sum()).backward()

    f_upd = flops(fwd_bwd) * epochs
    policy_floats = 66 + 2 + 1 + 1 + 1 + 1 + 1 + 2 * 2  # obs, actions, reward, done, value, log-prob, return/adv, mean/std
    return dict(encoder_flops=f_enc, policy_rollout_flops=f_pol, ppo_update_flops=f_upd, total_flops=f_enc + f_pol + f_upd,
                storage_bytes=4 * policy_floats, storage_bytes_with_patch=4 * (policy_floats + 64 * 64), patch_bytes_written=4 * 64 * 64)


def print_table(res: dict) -> None:
    print(f"train throughput, {res['preset']} on {res['device']}")
    print(f"{'variant':<26}{'envs':>8}{'rollout env-steps/s':>22}{'train env-steps/s':>20}")
    for r in res["results"]:
        if "error" in r:
            print(f"{r['variant']:<26}{r['envs']:>8}  failed: {r['error'][:120]}")
            continue
        print(f"{r['variant']:<26}{r['envs']:>8}{r['rollout_env_steps_per_s']:>22,.0f}{r['train_env_steps_per_s']:>20,.0f}")
    w = res.get("work_per_env_step")
    if w:
        print(f"work per env-step: {w['total_flops'] / 1e6:.1f} MFLOP (encoder {w['encoder_flops'] / 1e6:.1f}, policy {w['policy_rollout_flops'] / 1e3:.0f} k, "
              f"PPO update {w['ppo_update_flops'] / 1e3:.0f} k); rollout storage {w['storage_bytes']} B ({w['storage_bytes_with_patch']} B with the patch)")
    print("phases (s per iteration, synchronised):")
    for k, ph in res["phases"].items():
        print(f"  {k}: " + ", ".join(f"{n} {t:.3f}" for n, t in sorted(ph.items(), key=lambda kv: -kv[1])))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", default=None, help="comma-separated env counts (default 1024,4096,16384,65536 on CUDA, 64,256 on CPU)")
    ap.add_argument("--preset", default="hmmwv")
    ap.add_argument("--device", default=None)
    ap.add_argument("--variants", default="baseline,no_patch_storage,bf16,tuned")
    ap.add_argument("--iterations", type=int, default=3, help="timed iterations per measurement")
    ap.add_argument("--steps-per-env", type=int, default=32)
    ap.add_argument("--json", action="store_true", help="print the JSON result instead of the table")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: 16 envs, 8 steps, 1 iteration")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    wp.init()
    from vwarp.train import default_device, device_name

    device = args.device or default_device()
    if args.quick:
        args.envs, args.steps_per_env, args.iterations = args.envs or "16", 8, 1
    envs = [int(x) for x in (args.envs or ("1024,4096,16384,65536" if device.startswith("cuda") else "64,256")).split(",")]
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            print(f"error: unknown variant {v!r}; choose from {', '.join(VARIANTS)}", file=sys.stderr)
            return 2
    res = dict(device=device_name(device), warp_device=device, preset=args.preset, results=[], phases={},
               work_per_env_step=work_per_env_step(args.preset, args.steps_per_env))
    for n in envs:
        for v in variants:
            try:
                row, phases = measure(v, n, args.preset, device, args.iterations, args.steps_per_env)
            except Exception as e:  # e.g. out of memory at a large env count: record it, go on
                import traceback

                traceback.print_exc()
                res["results"].append(dict(variant=v, envs=n, error=f"{type(e).__name__}: {e}"[:500]))
                continue
            res["results"].append(row)
            res["phases"][f"{v}/{n}"] = phases
            print(f"{v} {n}: rollout {row['rollout_env_steps_per_s']:,.0f}, train {row['train_env_steps_per_s']:,.0f} env-steps/s", file=sys.stderr, flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(res, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print_table(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
