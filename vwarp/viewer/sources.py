"""What the viewer shows comes from: run directories, checkpoints, rollout files, or a generated demo.

Policies are rebuilt from a checkpoint's ``actor_state_dict`` (read with ``weights_only=True`` by
:func:`vwarp.learn.checkpoint.load_checkpoint`) in the network of the run's settings
(:class:`vwarp.learn.policy.VertiSelectorModel`, as :mod:`vwarp.evaluate` does) and act
deterministically (the Gaussian's mean).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable


def run_config(run_dir) -> dict:
    """The run's ``config.json`` (``{"settings": ..., "rsl_rl": ..., ...}``)."""
    p = Path(run_dir) / "config.json"
    if not p.is_file():
        raise FileNotFoundError(f"{run_dir} holds no vwarp run (no config.json)")
    return json.loads(p.read_text())


def latest_checkpoint(run_dir) -> Path | None:
    """The checkpoint with the highest iteration in ``run_dir/checkpoints`` (None if there is none)."""
    ck = sorted((Path(run_dir) / "checkpoints").glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]) if p.stem.split("_")[1].isdigit() else -1)
    return ck[-1] if ck else None


def checkpoint_preset(path) -> str | None:
    """The preset stored in a checkpoint's metadata (None if absent)."""
    from ..learn.checkpoint import load_checkpoint

    blob = load_checkpoint(path)
    return (blob.get("meta") or {}).get("preset")


def load_policy(path, env, run_config: dict | None = None) -> Callable:
    """An ``act(obs, env)`` of the checkpoint's actor (deterministic), built for ``env``'s observations.

    ``env`` must provide the observations the policy was trained on (the SWAE latent: create it with the
    default encoder, not ``encoder=False``). ``run_config`` is the run's ``config.json`` (its settings
    say which observation groups and action prior the actor has); without it the paper's actor is
    assumed. The actor is rebuilt as :func:`vwarp.evaluate.load_policy_actor` does (weights_only load).
    """
    from ..encoders.swae import other_encoder
    from ..evaluate import load_policy_actor, policy_settings
    from ..learn.checkpoint import CheckpointError, load_checkpoint

    blob = load_checkpoint(path, map_location=str(env.device))
    if not isinstance(blob.get("actor_state_dict"), dict) or not blob["actor_state_dict"]:
        raise CheckpointError(f"{path} holds no actor_state_dict")
    if getattr(env, "encoder", None) is None:
        raise ValueError("the policy needs the SWAE latent: build the env with its encoder (encoder=None, not False)")
    ids = other_encoder(blob, env.encoder)
    if ids:
        raise ValueError(f"{path} was trained with SWAE encoder {ids[0]}, the env's encoder is {ids[1]}: its observations would differ")
    act = load_policy_actor(env, Path(path), policy_settings(blob, run_config), blob, from_config=run_config is not None)
    act.__name__ = f"policy:{Path(path).name}"
    return act


def make_env(preset: str, terrain, num_envs: int, level: int, encoder=False, seed: int = 0, device="cpu"):
    """A :class:`~vwarp.env.nav_env.TerrainNavEnv` with every episode on ``level``.

    ``encoder``: False (no SWAE; for planners), True (the preset's shipped SWAE, for policies) or an
    encoder module.
    """
    from ..env.nav_env import TerrainNavEnv

    enc = None if encoder is True else (False if encoder is False or encoder is None else encoder)
    return TerrainNavEnv(int(num_envs), preset=preset, terrain=terrain, device=device, encoder=enc, fixed_level=int(level), seed=seed)


def demo_terrain(preset: str = "v4w", seed: int = 0, num_levels: int = 20, device="cpu"):
    """A generated rock testbed as a small level set (coarser than the training terrain, quick to build)."""
    from ..terrain import TerrainSet, flat_like, rock_testbed
    from ..terrain.generate import ROCK_PRESETS

    base = ROCK_PRESETS[preset]
    rugged = rock_testbed(preset, seed=seed, nx=max(2, base.nx // 2), ny=max(2, base.ny // 2))
    return TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=num_levels, device=device)
