"""Record roll/pitch data from the simulator and train WMVCT's footprint model: ``python -m vwarp.planners.wmvct_train``.

Data: ``--envs`` vehicles drive on the preset's *training* terrain (levels drawn uniformly from all 100)
for ``--steps`` control steps with a noisy goal-seeking policy (OP steering plus an Ornstein-Uhlenbeck
perturbation, random speed), as :class:`~vwarp.env.nav_env.TerrainNavEnv` episodes. Before every step
the pose ``(x, y, yaw)``, the level weight and the true roll and pitch of the full 6-DoF model are
recorded; the first 5 steps of an episode (settling after the drop) and states tilted past 60 deg are
dropped. The footprint features (:mod:`vwarp.planners.footprint`) are then cut at every recorded pose.
A held-out set is recorded the same way on the *test* terrain's evaluation level.

Training: Adam, MSE on (roll, pitch) in rad, on the CPU; the network learns the residual over the plane
fit. The script prints the held-out RMSE (deg) of the network and of the plane-fit baseline (all states,
and those within the paper's 30 deg threshold) and writes ``vwarp/planners/weights/wmvct_<preset>.npz``.
Runs in about a minute per preset on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
import torch


def record(preset: str, terrain_name: str, envs: int, steps: int, seed: int, device: str = "cpu", level: int | None = None) -> dict:
    """Drive and record poses, level weights and true roll/pitch (see the module docstring); ``level``: one fixed level, else uniform."""
    import warp as wp

    from ..curriculum import make_sampler
    from ..env.nav_env import TerrainNavEnv
    from ..terrain import named_terrain
    from .footprint import Footprint

    terrain = named_terrain(terrain_name, preset, device=device)
    sampler = make_sampler("uniform", terrain.num_levels, device=wp.get_device(device), seed=seed) if level is None else None
    env = TerrainNavEnv(envs, preset=preset, terrain=terrain, sampler=sampler, device=device, encoder=False, seed=seed, validate_actions=False, fixed_level=level)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    ou = torch.zeros(envs, device=env.device)
    speed = torch.rand(envs, generator=gen, device=env.device) * 0.7 + 0.3
    rows = []
    obs = env.get_observations()
    for step in range(steps):
        pos = wp.to_torch(env.state.pos)
        keep = (env.episode_length_buf >= 5) & (env.rpy[:, :2].abs().amax(dim=1) < math.radians(60.0))
        rows.append(torch.cat([pos[:, :2], env.rpy[:, 2:3], wp.to_torch(env.model.level_weight)[:, None], env.rpy[:, :2]], 1)[keep].clone())
        ou = 0.85 * ou + 0.35 * torch.randn(envs, generator=gen, device=env.device)
        new = env.episode_length_buf == 0
        speed = torch.where(new | (torch.rand(envs, generator=gen, device=env.device) < 0.02), torch.rand(envs, generator=gen, device=env.device) * 0.7 + 0.3, speed)
        steer = (env.heading_error * math.pi + ou).clamp(-1, 1)
        obs, *_ = env.step(torch.stack([steer, speed], 1))
    data = torch.cat(rows).cpu().numpy().astype(np.float32)
    fp = Footprint(env.params, terrain)
    t = torch.as_tensor(data, device=env.device)
    feats, _ = fp.features(t[:, 0], t[:, 1], t[:, 2], t[:, 3])
    return {"features": feats.cpu().numpy(), "target": data[:, 4:6], "offsets": fp.offsets_np, "wheelbase": env.params.wheelbase}


def train(train_set: dict, val_set: dict, iterations: int = 4000, batch: int = 2048, lr: float = 3e-3, hidden: int = 24, seed: int = 0, log=print):
    """Fit a :class:`~vwarp.planners.footprint.RollPitchModel`; returns ``(model, report)``."""
    from .footprint import RollPitchModel, plane_fit_roll_pitch

    torch.manual_seed(seed)
    x = torch.as_tensor(train_set["features"])
    y = torch.as_tensor(train_set["target"])
    xv = torch.as_tensor(val_set["features"])
    yv = torch.as_tensor(val_set["target"])
    model = RollPitchModel(x.shape[1], hidden)
    model.set_footprint(train_set["offsets"], train_set["wheelbase"])
    model.x_mean.copy_(x.mean(0))
    model.x_std.copy_(x.std(0).clamp(min=1e-6))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations, eta_min=lr * 0.02)
    g = torch.Generator().manual_seed(seed)
    for it in range(iterations):
        idx = torch.randint(0, x.shape[0], (batch,), generator=g)
        loss = torch.nn.functional.mse_loss(model(x[idx]), y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if (it + 1) % 1000 == 0:
            with torch.no_grad():
                rm = torch.sqrt(((model(xv) - yv) ** 2).mean(0))
            log(f"  it {it + 1:5d}  train mse {loss.item():.2e}  held-out rmse roll {math.degrees(rm[0]):.2f} deg, pitch {math.degrees(rm[1]):.2f} deg")
    model.eval()
    with torch.no_grad():
        rm = torch.sqrt(((model(xv) - yv) ** 2).mean(0)).numpy()
    plane = plane_fit_roll_pitch(val_set["features"], val_set["offsets"], val_set["wheelbase"])
    rp = np.sqrt(((plane - val_set["target"]) ** 2).mean(0))
    rz = np.sqrt((val_set["target"] ** 2).mean(0))
    with torch.no_grad():
        pred = model(xv).numpy()
    small = np.abs(val_set["target"]).max(1) < math.radians(30.0)  # states within the paper's 30 deg threshold
    rs = np.sqrt(((pred[small] - val_set["target"][small]) ** 2).mean(0))
    rps = np.sqrt(((plane[small] - val_set["target"][small]) ** 2).mean(0))
    report = {
        "train_samples": int(x.shape[0]),
        "val_samples": int(xv.shape[0]),
        "val_rmse_roll_deg": float(np.degrees(rm[0])),
        "val_rmse_pitch_deg": float(np.degrees(rm[1])),
        "plane_rmse_roll_deg": float(np.degrees(rp[0])),
        "plane_rmse_pitch_deg": float(np.degrees(rp[1])),
        "zero_rmse_roll_deg": float(np.degrees(rz[0])),
        "zero_rmse_pitch_deg": float(np.degrees(rz[1])),
        "val_below30_share": float(small.mean()),
        "val_below30_rmse_roll_deg": float(np.degrees(rs[0])),
        "val_below30_rmse_pitch_deg": float(np.degrees(rs[1])),
        "plane_below30_rmse_roll_deg": float(np.degrees(rps[0])),
        "plane_below30_rmse_pitch_deg": float(np.degrees(rps[1])),
    }
    return model, report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vwarp.planners.wmvct_train", description="Train WMVCT's roll/pitch footprint model on data from the simulator (CPU).")
    ap.add_argument("--preset", default="hmmwv", choices=["hmmwv", "v4w"])
    ap.add_argument("--envs", type=int, default=256, help="vehicles recorded in parallel")
    ap.add_argument("--steps", type=int, default=600, help="control steps (0.1 s) recorded per vehicle")
    ap.add_argument("--iterations", type=int, default=4000, help="Adam steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="Warp device of the recording")
    ap.add_argument("--out", default=None, help="output .npz (default: the shipped weights path of the preset)")
    args = ap.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    from ..terrain import NAMED_TERRAINS
    from .footprint import weights_path

    t0 = time.time()
    tr = record(args.preset, "train", args.envs, args.steps, args.seed, args.device)
    va = record(args.preset, "test", max(16, args.envs // 4), max(100, args.steps // 3), args.seed + 1, args.device, level=NAMED_TERRAINS["test"].eval_level)
    print(f"recorded {len(tr['target'])} training and {len(va['target'])} held-out states in {time.time() - t0:.0f} s")
    model, rep = train(tr, va, iterations=args.iterations, seed=args.seed)
    out = args.out or weights_path(args.preset)
    meta = dict(preset=args.preset, grid=5, envs=args.envs, steps=args.steps, seed=args.seed, **{k: round(v, 3) if isinstance(v, float) else v for k, v in rep.items()})
    model.save(out, meta)
    print(
        f"held-out RMSE (deg): network roll {rep['val_rmse_roll_deg']:.2f} / pitch {rep['val_rmse_pitch_deg']:.2f}; "
        f"plane fit {rep['plane_rmse_roll_deg']:.2f} / {rep['plane_rmse_pitch_deg']:.2f}; predicting 0: {rep['zero_rmse_roll_deg']:.2f} / {rep['zero_rmse_pitch_deg']:.2f}"
    )
    print(
        f"  states within 30 deg ({100 * rep['val_below30_share']:.0f} % of the held-out set): network {rep['val_below30_rmse_roll_deg']:.2f} / "
        f"{rep['val_below30_rmse_pitch_deg']:.2f}, plane fit {rep['plane_below30_rmse_roll_deg']:.2f} / {rep['plane_below30_rmse_pitch_deg']:.2f}"
    )
    print(f"wrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
