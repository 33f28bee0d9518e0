"""``python -m vwarp.export``: the deployment files of any checkpoint of a training run.

A run writes ``RUN_DIR/export/`` for its final policy only; the checkpoint to deploy is often another one (the
val-selected ``checkpoints/model_best.pt`` of ``--select-on``, or an earlier iteration). This writes the same files for
any of them::

    python -m vwarp.export --policy RUN_DIR/checkpoints/model_best.pt --out DIR [--no-onnx] [--overwrite]

``DIR/policy.pt`` (TorchScript) and ``DIR/policy.onnx``: the actor with its frozen SWAE encoder, from the normalised
64 x 64 patch, heading error and speed (plus the height range or the height scan where the policy reads them) to
[steering, speed] in [-1, 1]; ``DIR/policy.json``: the scales and the patch geometry, as read by
:class:`vwarp.learn.export.OnboardPolicy`. The checkpoint is read with ``weights_only=True`` (see
:mod:`vwarp.learn.checkpoint`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .learn.export import EXPORT_FILES


def export_checkpoint(policy, out_dir, onnx: bool = True) -> dict:
    """Export the policy of ``policy`` (a run directory, whose latest checkpoint is taken, or a checkpoint file) to
    ``out_dir``; returns :func:`vwarp.learn.export.export_policy`'s file record plus ``checkpoint``. Raises
    :class:`vwarp.evaluate.EvaluateError` for a checkpoint that cannot be read or does not match its run."""
    from .env.nav_env import TerrainNavEnv
    from .evaluate import load_policy, policy_runner
    from .learn.export import export_policy

    ckpt, cfg, blob, settings, encoder = load_policy(policy, "cpu")
    env = TerrainNavEnv(1, preset=settings.preset, device="cpu", encoder=encoder, action_repeat=settings.action_repeat, height_scan_obs=settings.height_scan_obs)
    runner = policy_runner(env, ckpt, settings, blob, from_config=cfg is not None)
    files = export_policy(runner, env.encoder, out_dir, env.params.max_speed, env.params.max_steer, env.patch_size, onnx=onnx,
                          relief=settings.relief_obs, height_scan=settings.height_scan_obs, decision_period=env.dt * env.action_repeat)
    return dict(files, checkpoint=str(ckpt))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vwarp.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, metavar="RUN_DIR_OR_CHECKPOINT", help="a run directory of python -m vwarp.train (its latest checkpoint) or a checkpoint file")
    ap.add_argument("--out", required=True, metavar="DIR", help="folder for policy.pt, policy.onnx and policy.json")
    ap.add_argument("--no-onnx", action="store_true", help="TorchScript only")
    ap.add_argument("--overwrite", action="store_true", help="replace export files already in --out")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    wp.init()
    from .cli import output_dir_error
    from .evaluate import EvaluateError

    err = output_dir_error(args.out, "--out")
    if err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    there = [n for n in EXPORT_FILES if (Path(args.out) / n).exists()]
    if there and not args.overwrite:
        print(f"error: --out {args.out} already holds {', '.join(there)}; pass --overwrite to replace them", file=sys.stderr)
        return 2
    try:
        files = export_checkpoint(args.policy, args.out, onnx=not args.no_onnx)
    except EvaluateError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"exported {files['checkpoint']}:")
    for k in ("torchscript", "onnx", "meta"):
        if k in files:
            print(f"  {k:<11}: {files[k]}")
    print(f"run it onboard with: from vwarp.learn.export import OnboardPolicy; OnboardPolicy({files['torchscript']!r})(heights, heading_error, speed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
