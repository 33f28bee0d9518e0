"""Training on the CPU: the paper's network, python -m vwarp.train, checkpoints, resume, export, safety."""

import contextlib
import csv
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp

from vwarp import train
from vwarp.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from vwarp.learn.policy import PaperNet

TINY = ["--preset", "v4w", "--num-envs", "16", "--steps-per-env", "32", "--eval-every", "3", "--eval-trials", "4", "--easy-trials", "4", "--device", "cpu", "--quiet"]


def test_paper_network_shapes_and_trainable_mapper():
    net = PaperNet(66, 4)
    assert net.mapper.in_features == 64 and net.mapper.out_features == 16
    assert net.mapper.weight.requires_grad
    dims = [m.out_features for m in net.extractor if isinstance(m, torch.nn.Linear)]
    assert dims == [64, 128, 64, 32]
    assert net.extractor[0].in_features == 18
    head = [m.out_features for m in net.head if isinstance(m, torch.nn.Linear)]
    assert head == [64, 64, 4]
    x = torch.randn(5, 66)
    y = net(x)
    assert y.shape == (5, 4)
    # the latent goes through the mapper: changing it changes the output
    x2 = x.clone()
    x2[:, :64] += 1.0
    assert not torch.allclose(net(x2), y)


def test_goal_prior_actor_starts_at_straight_to_goal():
    """action_prior="goal": the action mean is the network's output plus straight-to-goal computed from the
    *raw* heading error (the normaliser's statistics undone); with the residual zeroed the actor is
    exactly straight-to-goal, and its ~0.01-scaled initial residual keeps it close."""
    from tensordict import TensorDict

    from vwarp.learn.policy import VertiSelectorModel

    torch.manual_seed(0)
    x = torch.randn(256, 66)
    x[:, 64] = torch.rand(256) * 2 - 1  # heading error / pi
    obs = TensorDict({"policy": x}, batch_size=[256])
    dist = {"class_name": "GaussianDistribution", "init_std": 0.8}
    m = VertiSelectorModel(obs, {"actor": ["policy"], "critic": ["policy"]}, "actor", 2, obs_normalization=True, distribution_cfg=dist, action_prior="goal")
    m.obs_normalizer._mean.normal_()
    m.obs_normalizer._std.uniform_(0.3, 3.0)
    expect = torch.stack([(3.0 * x[:, 64]).clamp(-1, 1), torch.ones(256)], dim=1)
    with torch.no_grad():
        assert (m(obs) - expect).abs().max() < 0.05
        last = [l for l in m.mlp.net.modules() if isinstance(l, torch.nn.Linear)][-1]
        last.weight.zero_()
        torch.testing.assert_close(m(obs), expect, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="action prior"):
        VertiSelectorModel(obs, {"actor": ["policy"], "critic": ["policy"]}, "actor", 2, distribution_cfg=dist, action_prior="mppi")
    # a distribution with several output heads is refused by name (was a TypeError from nn.Linear)
    with pytest.raises(ValueError, match="BetaDistribution needs"):
        VertiSelectorModel(obs, {"actor": ["policy"], "critic": ["policy"]}, "actor", 2, distribution_cfg={"class_name": "BetaDistribution"})


@pytest.fixture(scope="module")
def vs_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "vs"
    rc = train.main(TINY + ["--sampler", "vs", "--iterations", "3", "--run-dir", str(run)])
    assert rc == 0
    return run


def _rows(run):
    return train.metrics_rows(run)


def test_run_directory_contents(vs_run):
    cfg = json.loads((vs_run / "config.json").read_text())
    assert cfg["settings"]["sampler"] == "vs" and cfg["settings"]["preset"] == "v4w"
    assert (vs_run / "checkpoints" / "model_2.pt").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in vs_run.iterdir())
    summary = json.loads((vs_run / "summary.json").read_text())
    assert summary["iterations"] == 3 and summary["env_steps"] == 3 * 16 * 32
    assert summary["device_name"] == train.device_name("cpu") and summary["device_name"].startswith("CPU: ")
    assert summary["test"]["policy"]["trials"] == 4
    assert summary["easy"]["policy"]["trials"] == 4 and summary["easy"]["straight_to_goal"]["trials"] == 4
    # the paired comparison counts, trial by trial, the successes only one of the two had
    pol, stg = summary["easy"]["policy"]["outcomes"], summary["easy"]["straight_to_goal"]["outcomes"]
    a_only = sum(p == "success" and q != "success" for p, q in zip(pol, stg))
    b_only = sum(q == "success" and p != "success" for p, q in zip(pol, stg))
    assert (summary["easy"]["paired"]["a_only"], summary["easy"]["paired"]["b_only"]) == (a_only, b_only)
    # the training reward carries the goal bonus of the authors' code by default
    assert cfg["settings"]["goal_bonus"] == 3000.0 and cfg["task"]["reward"]["goal_bonus"] == 3000.0
    # the default encoder precision "auto" is recorded as what it resolved to on this CPU
    from vwarp.encoders.swae import native_bf16

    assert cfg["settings"]["encoder_precision"] == ("bf16" if native_bf16("cpu") else "fp32")
    rows = _rows(vs_run)
    assert [int(r["iteration"]) for r in rows] == [3]


def test_train_efficiency_averages_only_where_every_seed_was_evaluated(monkeypatch):
    """Seed 1 stopped one evaluation later than seed 0: the curve's mean covers iterations 10 and 20 only (before, the
    last point was seed 1's value alone, a jump in the mean that no run made)."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import train_efficiency

    def row(seed, it, succ):
        return dict(sampler="vs", seed=seed, iteration=it, env_steps=1000 * it, wall_time_s=6.0 * it, test_successes=succ, test_trials=50)

    rows = [row(0, 10, 4), row(0, 20, 8), row(1, 10, 6), row(1, 20, 10), row(1, 21, 30), row(0, 10, 0) | dict(sampler="uniform")]
    t = train_efficiency.seed_table(rows, "vs")
    assert t["iterations"] == [10, 20, 21] and t["complete"].tolist() == [True, True, False]
    assert t["successes"][:, t["complete"]].mean(0).tolist() == [5.0, 9.0]
    assert np.isnan(t["successes"][0, 2]) and t["successes"][1, 2] == 30.0 and t["env_steps"].tolist() == [10000, 20000, 21000]
    # runs stopped by a wall-time budget an iteration apart and resumed: seed 1 evaluates at 9, 19, 29, seed 0 at 10, 20, 30;
    # one column per evaluation (before: six columns, none with both seeds, so no mean at all)
    rows = [row(0, 10, 4), row(0, 20, 8), row(0, 30, 12), row(1, 9, 6), row(1, 19, 10), row(1, 29, 14)]
    t = train_efficiency.seed_table(rows, "vs")
    assert t["iterations"] == [9, 19, 29] and t["complete"].all() and t["successes"].mean(0).tolist() == [5.0, 9.0, 13.0]
    assert t["env_steps"].tolist() == [9500, 19500, 29500]
    # three seeds stopped at 42, 44 and 48 and resumed: still one column per evaluation, every one complete
    rows = [row(s, i, 5) for s in range(3) for i in (10, 20)] + [row(s, 40 + d + k, 5) for s, d in enumerate((2, 4, 8)) for k in (0, 10, 20)]
    t = train_efficiency.seed_table(rows, "vs")
    assert t["iterations"] == [10, 20, 42, 52, 62] and t["complete"].all()


def test_paper_table_rows_show_the_paper_and_the_authors_logged_runs(monkeypatch):
    """A Table I row holds the paper's figure, the three VS runs the authors' code logged (0.26 / 0.44 / 0.30 of 50
    trials: 13, 22, 15, mean 16.7), and ours per seed with their mean; methods without logged runs show a dash."""
    import types

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import paper_table as P

    args = types.SimpleNamespace(preset="hmmwv", terrain="test", trials=50, eval_seed=12345, checkpoint="latest")
    row = lambda k: dict(successes=k, trials=50, time_mean=9.0, time_std=3.0, roll_mean=10.0, roll_var=5.0, pitch_mean=5.0, pitch_var=3.0)
    md = P.table_markdown(args, {"VS": [row(18), row(21)], "OP": [row(11)]})
    vs = next(ln for ln in md.splitlines() if ln.startswith("| VS |")).split(" | ")
    op = next(ln for ln in md.splitlines() if ln.startswith("| OP |")).split(" | ")
    assert vs[1:5] == ["32/50", "13, 22, 15 (16.7)", "18/50, 21/50", "19.5/50 (+-1.5)"]
    assert op[1:4] == ["14/50", "-", "11/50"]


def test_paper_table_curves_average_only_where_every_seed_was_evaluated(tmp_path, monkeypatch):
    """paper_table.py's training curves use the same per-seed table: the mean covers the evaluations every seed made, a
    run without metrics is left out, and no evaluations at all give no plot."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import paper_table as P
    import train_efficiency

    runs = []
    for seed, vals in enumerate(([4, 8], [6, 10, 30])):
        d = tmp_path / f"vs_s{seed}"
        d.mkdir()
        lines = ["iteration,env_steps,wall_time_s,test_successes,test_trials"] + [f"{10 * (k + 1)},{1000 * (k + 1)},{k},{v},50" for k, v in enumerate(vals)]
        (d / "metrics.csv").write_text("\n".join(lines) + "\n")
        runs.append(d)
    (tmp_path / "empty").mkdir()
    drawn = []
    real = train_efficiency.draw_seed_curve
    monkeypatch.setattr(train_efficiency, "draw_seed_curve", lambda ax, t, x, label, scale=1.0: (drawn.append((t, label, scale)), real(ax, t, x, label, scale)))
    png = P.plot_curves({"VS": runs + [tmp_path / "empty"]}, tmp_path / "c.png", "t")
    assert png is not None and png.stat().st_size > 0
    (t, label, scale), = drawn
    assert label == "VS (2 seeds)" and scale == 1 / 50 and t["complete"].tolist() == [True, True, False]
    assert (t["successes"][:, t["complete"]].mean(0) * scale).tolist() == [0.1, 0.18]
    assert P.plot_curves({"VS": [tmp_path / "empty"]}, tmp_path / "d.png", "t") is None


def test_train_efficiency_summarises_existing_runs(vs_run, tmp_path, monkeypatch):
    """``train_efficiency.py --from-runs`` reads sampler, seed and curve from the runs themselves, and
    refuses two runs of one (sampler, seed)."""
    import shutil

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import train_efficiency

    root = tmp_path / "runs"
    shutil.copytree(vs_run, root / "hmmwv_vs_s0")  # a name that says nothing true: the config decides
    (root / "not_a_run").mkdir()
    out = tmp_path / "out"
    assert train_efficiency.main(["--from-runs", str(root), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    row = _rows(vs_run)[-1]
    seed0 = summary["samplers"]["vs"]["seeds"]["0"]
    assert summary["preset"] == "v4w" and summary["num_envs"] == 16 and summary["iterations"] == [3]
    assert summary["devices"] == [train.device_name("cpu")]
    assert (seed0["final_successes"], seed0["final_trials"]) == (int(row["test_successes"]), int(row["test_trials"]))
    assert (out / "curves.png").stat().st_size > 0 and len((out / "curves.csv").read_text().splitlines()) == 2
    stg = json.loads((vs_run / "summary.json").read_text())["test"]["straight_to_goal"]  # the run's own reference line
    assert summary["straight_to_goal"] == {"successes": 50.0 * stg["successes"] / stg["trials"], "per_run": {str(root / "hmmwv_vs_s0"): 50.0 * stg["successes"] / stg["trials"]}}
    # a run stopped before its summary (a wall-time cap) counts with the evaluations it made (before: left out)
    stopped = root / "hmmwv_vs_s1"
    shutil.copytree(vs_run, stopped)
    (stopped / "summary.json").unlink()
    cfg = json.loads((stopped / "config.json").read_text())
    cfg["settings"]["seed"] = 1
    (stopped / "config.json").write_text(json.dumps(cfg))
    assert train_efficiency.main(["--from-runs", str(root), "--out", str(out), "--concurrent-runs", "9"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["samplers"]["vs"]["seeds"]) == ["0", "1"] and summary["stopped"] == ["hmmwv_vs_s1"]
    assert summary["concurrent_runs"] == 9 and summary["iterations"] == [3]
    elsewhere = root / "hmmwv_vs_s2"  # a run evaluated on other ground than the test terrain is refused
    shutil.copytree(vs_run, elsewhere)
    cfg["settings"].update(seed=2, eval_terrain="train")
    (elsewhere / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(SystemExit, match="evaluated on 'train'"):
        train_efficiency.main(["--from-runs", str(root), "--out", str(out)])
    shutil.rmtree(elsewhere)
    shutil.copytree(vs_run, root / "copy")
    with pytest.raises(SystemExit, match="both 'vs' seed 0"):
        train_efficiency.main(["--from-runs", str(root), "--out", str(out)])
    # a run of other learning settings (a sweep's, in a folder of its own) is a curve of its own beside the default's
    shutil.rmtree(root / "copy")
    sweep = tmp_path / "sweep"
    shutil.copytree(vs_run, sweep / "b1s0")
    cfg = json.loads((sweep / "b1s0" / "config.json").read_text())
    cfg["settings"].update(vs_beta=1.0, privileged_critic=True, max_minutes=7.4, select_on="val")  # the last two: not learning settings
    (sweep / "b1s0" / "config.json").write_text(json.dumps(cfg))
    assert train_efficiency.main(["--from-runs", str(root), str(sweep), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["samplers"]) == ["vs", "vs privileged_critic vs_beta=1"]
    assert sorted(summary["samplers"]["vs privileged_critic vs_beta=1"]["seeds"]) == ["0"] and summary["source"] == [str(root), str(sweep)]
    assert train_efficiency.run_label(dict(train.TrainSettings(sampler="manual", num_mini_batches=32, seed=4, device="cuda:0").__dict__)) == "manual num_mini_batches=32"
    # a config from before a setting existed: the value those runs had (no goal bonus; PPO's 4 x 5 update)
    assert train_efficiency.run_label({"sampler": "vs", "device": "cpu"}) == "vs goal_bonus=None num_learning_epochs=5 num_mini_batches=4"


def test_train_efficiency_reuses_only_the_runs_it_was_asked_for(vs_run, tmp_path, monkeypatch):
    """A finished run in --out is reused only when its settings are the ones asked for (else a clear error, not a summary
    that names settings the runs did not have); --quick shrinks only what was not given; bad names are refused up front."""
    import shutil

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import train_efficiency

    st = json.loads((vs_run / "config.json").read_text())["settings"]
    out = tmp_path / "eff"
    shutil.copytree(vs_run, out / "v4w_vs_s0")
    same = ["--samplers", "vs", "--seeds", "0", "--preset", "v4w", "--num-envs", str(st["num_envs"]), "--iterations", str(st["iterations"]),
            "--eval-every", str(st["eval_every"]), "--eval-trials", str(st["eval_trials"]), "--device", "cpu", "--out", str(out)]
    calls = []
    monkeypatch.setattr(train, "main", lambda argv: calls.append(list(argv)) or 2)
    with pytest.raises(SystemExit, match=r"holds a finished run of other settings: num_envs 16 \(asked: 8\)"):
        train_efficiency.main(same[:7] + ["8"] + same[8:])
    assert train_efficiency.main(same) == 0 and calls == []  # reused, nothing trained
    assert json.loads((out / "summary.json").read_text())["num_envs"] == st["num_envs"]
    with pytest.raises(SystemExit, match="training vs seed 1 failed"):  # (the fake training fails: its argv is what counts)
        train_efficiency.main(["--quick", "--preset", "hmmwv", "--eval-trials", "50", "--samplers", "vs", "--seeds", "1", "--out", str(out)])
    argv = calls[-1]
    assert argv[argv.index("--preset") + 1] == "hmmwv" and argv[argv.index("--eval-trials") + 1] == "50" and argv[argv.index("--num-envs") + 1] == "16"
    for bad in (["--samplers", "bogus"], ["--seeds", "a"], ["--seeds", "0,0"]):
        with pytest.raises(SystemExit):
            train_efficiency.main(bad + ["--out", str(out)])
    assert len(calls) == 1


def test_stuck_end_setting_reaches_the_training_task_only(tmp_path):
    s = train.TrainSettings(preset="hmmwv", stuck_end=4.0, gamma=0.98)
    r = s.task().reward
    assert (r.stuck_end_time, r.stuck_end_discount, r.goal_bonus) == (4.0, 0.98, 3000.0)
    # with --action-repeat K PPO discounts by gamma per K control steps: the charge, per control step, by gamma^(1/K)
    assert train.TrainSettings(preset="hmmwv", stuck_end=4.0, gamma=0.98, action_repeat=4).task().reward.stuck_end_discount == pytest.approx(0.98 ** 0.25)
    assert train.TrainSettings(preset="hmmwv").task().reward.stuck_end_time == 0.0  # off by default
    assert train.parse_args(["--stuck-end", "3"]).stuck_end == 3.0
    for bad in ("-1", "0.01", "20"):  # negative, under one control step, not shorter than the episode
        assert train.main(["--stuck-end", bad, "--run-dir", str(tmp_path / "run")]) != 0
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_goal_bonus_setting_reaches_the_task():
    assert train.TrainSettings(preset="v4w", goal_bonus=0.0).task().reward.goal_bonus == 0.0
    assert train.TrainSettings(preset="v4w", goal_bonus=None).task().reward.goal_bonus == 0.0  # the task's own (paper) value
    t = train.TrainSettings(preset="hmmwv", goal_bonus=250.0).task()
    assert t.reward.goal_bonus == 250.0 and t.reward.progress_weight == 50.0
    with pytest.raises(ValueError, match="goal_bonus"):
        train.TrainSettings(goal_bonus=-1.0).task()


def test_vertiselector_moves_q_away_from_uniform(vs_run):
    row = _rows(vs_run)[-1]
    q = np.array([float(v) for k, v in row.items() if k.startswith("q_")])
    assert q.size == 100
    assert abs(q.sum() - 1.0) < 1e-3
    assert np.abs(q - 1.0 / q.size).max() > 1e-3


def test_checkpoint_round_trip_includes_sampler(vs_run):
    blob = load_checkpoint(vs_run / "checkpoints" / "model_2.pt")
    assert blob["iter"] == 2 and blob["sampler_name"] == "vs"
    assert "actor_state_dict" in blob and "optimizer_state_dict" in blob
    env, runner = train.build(train.TrainSettings(**json.loads((vs_run / "config.json").read_text())["settings"]), None)
    q_fresh = env.sampler.probabilities().clone()
    runner.alg.scores.partial_sum += 1.0  # a leftover that must not survive the load
    runner.load(str(vs_run / "checkpoints" / "model_2.pt"))
    from vwarp.curriculum import make_sampler

    restored = make_sampler(blob["sampler_name"], env.sampler.num_levels, device="cpu", **blob["sampler"]["config"])
    restored.load_state_dict(blob["sampler"])
    q_loaded = restored.probabilities()
    # the envs restart after a load: levels drawn from the restored sampler (and counted by it), the
    # start/goal stream going on where the run left it, no unfinished-episode sums from the old episodes
    saved = blob["sampler"]
    assert int(env.sampler.stats()["episodes_sampled"].sum()) == int(saved["episodes_sampled"].sum()) + env.num_envs
    assert int(env._counter.numpy()[0]) == blob["env_episode_counter"] + 1 and blob["env_episode_counter"] > 1
    assert float(runner.alg.scores.partial_sum.abs().sum()) == 0.0 and int(runner.alg.scores.partial_len.sum()) == 0
    assert torch.equal(torch.get_rng_state(), blob["torch_rng"])
    row = _rows(vs_run)[-1]
    q_run = torch.tensor([float(v) for k, v in row.items() if k.startswith("q_")], dtype=torch.float64)
    assert torch.allclose(q_loaded.cpu(), q_run, atol=1e-4)
    assert not torch.allclose(q_fresh.cpu(), q_run, atol=1e-4)
    for k, v in blob["actor_state_dict"].items():
        assert torch.equal(runner.alg.actor.state_dict()[k].cpu(), v)
    assert runner.next_iteration == 3


def test_resume_continues_the_iteration_count(vs_run, tmp_path):
    import shutil

    run = tmp_path / "resumed"
    shutil.copytree(vs_run, run)
    before = json.loads((run / "summary.json").read_text())
    rc = train.main(TINY + ["--run-dir", str(run), "--resume", "--iterations", "3"])
    assert rc == 0
    # the earlier summary is kept under the iteration count it describes; summary.json is the resumed run's
    assert json.loads((run / f"summary_at_{before['iterations']}.json").read_text()) == before
    assert json.loads((run / "summary.json").read_text())["iterations"] == before["iterations"] + 3
    assert [int(r["iteration"]) for r in _rows(run)] == [3, 6]
    assert (run / "checkpoints" / "model_5.pt").is_file()
    assert load_checkpoint(run / "checkpoints" / "model_5.pt")["iter"] == 5


def _check_export_agrees(run, relief: bool):
    """``relief``: the exported model takes the height range as its fourth input (a --relief-obs or --height-scan-obs run)."""
    import onnxruntime as ort

    from vwarp.learn.export import OnboardPolicy, patch_from_map, resample_map

    # the exported encoder runs in fp32 (what an onboard computer runs); compare with fp32 latents
    saved = json.loads((run / "config.json").read_text())["settings"]
    settings = train.TrainSettings(**{**saved, "encoder_precision": "fp32"})
    env, runner = train.build(settings, None)
    runner.load(str(train.latest_checkpoint(run)))
    policy = runner.get_inference_policy(device="cpu")
    obs = env.get_observations()
    with torch.no_grad():
        expected = policy(obs).clamp(-1, 1).numpy()
    ts = torch.jit.load(str(run / "export" / "policy.pt"))
    inputs = {"patch": env.patches.out_torch, "heading_error": obs["policy"][:, 64:65], "speed": obs["policy"][:, 65:66]}
    if relief:
        inputs["relief"] = obs["relief"]
    assert json.loads((run / "export" / "policy.json").read_text())["inputs"] == list(inputs)
    np.testing.assert_allclose(ts(*inputs.values()).numpy(), expected, atol=1e-4)
    sess = ort.InferenceSession(str(run / "export" / "policy.onnx"))
    got = sess.run(None, {k: v.numpy() for k, v in inputs.items()})[0]
    np.testing.assert_allclose(got, expected, atol=1e-4)
    # the onboard helper builds the same patch (and height range) from a raw elevation map
    onboard = OnboardPolicy(run / "export" / "policy.pt")
    heights = np.random.default_rng(0).uniform(0, 0.3, (33, 33))
    steer, speed = onboard(heights, heading_error=0.3, speed=0.2)
    args = [torch.from_numpy(patch_from_map(heights))[None, None], torch.tensor([[0.3 / np.pi]]), torch.tensor([[0.2 / env.params.max_speed]])]
    if relief:
        r = resample_map(heights)
        args.append(torch.tensor([[float(r.max() - r.min())]], dtype=torch.float32))
    a = ts(*args)[0]
    assert steer == pytest.approx(float(a[0]) * env.params.max_steer, abs=1e-5)
    assert speed == pytest.approx(float(a[1]) * env.params.max_speed, abs=1e-5)
    # the env's own raw heights (a 64 x 64 map of cell centres, the helper's default grid) give the env's action: the
    # helper cuts the same patch (with vertices spanning the square it was stretched by half a pixel)
    from vwarp.env.patch import PatchSampler

    raw = PatchSampler(env.terrain, env.num_envs, size=env.patch_size, normalisation="none")
    raw(env._px, env._py, env._pyaw, env._level_weight_t)
    he, sp = (float(v) for v in obs["policy"][0, 64:66])
    steer, speed = onboard(raw.out.numpy()[0, 0], heading_error=he * np.pi, speed=sp * env.params.max_speed)
    np.testing.assert_allclose(patch_from_map(raw.out.numpy()[0, 0]), env.patches.out.numpy()[0, 0], atol=2e-5)
    assert steer == pytest.approx(float(expected[0, 0]) * env.params.max_steer, abs=2e-4)
    assert speed == pytest.approx(float(expected[0, 1]) * env.params.max_speed, abs=2e-4)
    with pytest.raises(ValueError, match="speed must be finite"):
        onboard(heights, heading_error=0.3, speed=float("nan"))
    with pytest.raises(ValueError, match="grid must be one of"):
        OnboardPolicy(run / "export" / "policy.pt", grid="corners")
    return env


def test_exported_policy_agrees_with_in_process(vs_run):
    _check_export_agrees(vs_run, relief=False)


def test_export_command_writes_any_checkpoint_s_deployment_files(vs_run, tmp_path, capsys):
    """python -m vwarp.export: a run's latest checkpoint exported afresh acts as the run's own export does; an export
    already in --out is refused without --overwrite; a file that is no checkpoint is a message, not a traceback."""
    from vwarp import export

    out = tmp_path / "exp"
    assert export.main(["--policy", str(vs_run), "--out", str(out), "--no-onnx"]) == 0
    assert json.loads((out / "policy.json").read_text()) == json.loads((vs_run / "export" / "policy.json").read_text())
    assert not (out / "policy.onnx").exists()
    ours, own = torch.jit.load(str(out / "policy.pt")), torch.jit.load(str(vs_run / "export" / "policy.pt"))
    g = torch.Generator().manual_seed(0)
    patch, he, speed = torch.rand(5, 1, 64, 64, generator=g) * 2 - 1, torch.rand(5, 1, generator=g) * 2 - 1, torch.rand(5, 1, generator=g)
    np.testing.assert_allclose(ours(patch, he, speed).numpy(), own(patch, he, speed).numpy(), atol=1e-6)
    assert export.main(["--policy", str(vs_run), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert export.main(["--policy", str(vs_run), "--out", str(out), "--overwrite"]) == 0 and (out / "policy.onnx").is_file()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert export.main(["--policy", str(bad), "--out", str(tmp_path / "e2")]) == 2
    assert "corrupt" in capsys.readouterr().err and not (tmp_path / "e2").exists()


def test_height_scan_observation_reaches_actor_export_and_evaluation(tmp_path, capsys):
    """--height-scan-obs gives actor and critic the 8 x 8 metric height scan (64 inputs after the 18 of the paper's
    network); the exported models compute the same scan from the patch and its height range (their fourth input), so
    their actions agree with the in-process policy's; evaluate rebuilds the actor on an env that then provides the
    group; a resume must keep the setting."""
    from vwarp import evaluate
    from vwarp.env.height_scan import height_scan

    run = tmp_path / "scan"
    assert train.main(TINY + ["--sampler", "uniform", "--iterations", "2", "--height-scan-obs", "--run-dir", str(run)]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["settings"]["height_scan_obs"] is True
    assert cfg["rsl_rl"]["obs_groups"] == {"actor": ["policy", "height_scan"], "critic": ["policy", "height_scan"]}
    blob = load_checkpoint(train.latest_checkpoint(run))
    assert blob["actor_state_dict"]["mlp.extractor.0.weight"].shape[1] == 16 + 2 + 64
    env = _check_export_agrees(run, relief=True)
    meta = json.loads((run / "export" / "policy.json").read_text())
    assert meta["height_scan_cells"] == 8 and meta["relief_obs"] is False
    obs = env.get_observations()
    torch.testing.assert_close(obs["height_scan"], height_scan(env.patches.out_torch, 0.5 * obs["relief"][:, 0]))
    assert float(obs["height_scan"].abs().max()) > 0.01  # the v4w training terrain is not flat under every car
    assert evaluate.main(["--policy", str(run), "--trials", "2", "--device", "cpu", "--terrain", "test"]) == 0
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--no-height-scan-obs"]) == 2
    assert "--height-scan-obs False (the run's: True)" in capsys.readouterr().err


def test_relief_observation_and_privileged_critic(tmp_path):
    """--relief-obs gives the actor the patch's height range in metres (what the min-max patch hides) and
    --privileged-critic gives the critic goal distance, time left, roll, pitch and level weight; both
    reach the networks, and the exported policy takes the height range as a fourth input. The run's actor
    is also residual over straight-to-goal (--action-prior goal), which the exported models carry."""
    from vwarp.env.patch import cut_patches

    run = tmp_path / "relief"
    assert train.main(TINY + ["--sampler", "uniform", "--iterations", "2", "--relief-obs", "--privileged-critic", "--action-prior", "goal", "--run-dir", str(run)]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["rsl_rl"]["obs_groups"] == {"actor": ["policy", "relief"], "critic": ["policy", "relief", "privileged"]}
    assert cfg["rsl_rl"]["actor"]["action_prior"] == "goal" and "action_prior" not in cfg["rsl_rl"]["critic"]
    blob = load_checkpoint(train.latest_checkpoint(run))
    assert blob["actor_state_dict"]["mlp.net.extractor.0.weight"].shape[1] == 16 + 3
    assert blob["critic_state_dict"]["mlp.extractor.0.weight"].shape[1] == 16 + 3 + 5
    env = _check_export_agrees(run, relief=True)
    # the relief group is the raw patch's height range, the privileged group what the env knows
    obs = env.get_observations()
    raw = cut_patches(env.terrain, env._px, env._py, env._pyaw, env._level_weight_t, env.patches.out_torch.clone(), size=env.patch_size, normalisation="none")
    raw = wp.to_torch(raw) if not isinstance(raw, torch.Tensor) else raw
    rng = raw.flatten(1).amax(1) - raw.flatten(1).amin(1)
    assert torch.allclose(obs["relief"][:, 0], rng, atol=1e-5) and float(rng.max()) > 0.05
    priv = obs["privileged"]
    assert torch.allclose(priv[:, 0], env.dist) and torch.allclose(priv[:, 4], env.levels.float() / (env.terrain.num_levels - 1))
    assert torch.allclose(priv[:, 1], (env.max_episode_length - env.episode_length_buf).float() * env.dt)
    # the checkpoint alone (no config.json beside it): the message names the mismatch and why, not just torch's heading
    import shutil

    from vwarp import evaluate

    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(train.latest_checkpoint(run), lone / "relief.pt")
    with pytest.raises(evaluate.EvaluateError) as e:
        evaluate.run_evaluation(policy=str(lone / "relief.pt"), trials=2, device="cpu")
    assert "Missing key(s) in state_dict" in str(e.value) and "no config.json was found beside it" in str(e.value)  # (its actor is residual)
    assert len(str(e.value)) < 1000


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/vwarp_pwned",))


def test_malicious_checkpoint_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "vwarp-checkpoint/1", "actor_state_dict": {}, "payload": _Evil()}, path)
    if os.path.exists("/tmp/vwarp_pwned"):
        os.remove("/tmp/vwarp_pwned")
    with pytest.raises(CheckpointError, match="refusing to load"):
        load_checkpoint(path)
    assert not os.path.exists("/tmp/vwarp_pwned")


def test_corrupt_and_foreign_checkpoints_are_refused(tmp_path):
    good = save_checkpoint(tmp_path / "ok.pt", {"x": torch.ones(3)})
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"actor_state_dict": {}}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a vwarp checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_action_repeat_reaches_training_export_and_evaluation(tmp_path, capsys):
    """--action-repeat 4: the training env holds each action for 4 control steps, the export records the 0.4 s decision
    period, and evaluation rebuilds a policy that decides only at control steps 0, 4, 8, ... of an episode."""
    from vwarp import evaluate
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.learn.export import OnboardPolicy

    run = tmp_path / "repeat"
    assert train.main(TINY + ["--sampler", "uniform", "--iterations", "1", "--steps-per-env", "8", "--action-repeat", "4", "--run-dir", str(run)]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["settings"]["action_repeat"] == 4
    assert json.loads((run / "export" / "policy.json").read_text())["decision_period_s"] == pytest.approx(0.4)
    assert OnboardPolicy(run / "export" / "policy.pt").decision_period == pytest.approx(0.4)
    ck, run_cfg = evaluate.resolve_policy(str(run))
    blob = load_checkpoint(ck)
    assert evaluate.policy_settings(blob, None).action_repeat == 4  # a checkpoint without its run's config.json too
    # beside another run's config.json (repeat 1, uniform, its own env count) it is refused, not run at 10 Hz
    other_cfg = json.loads(json.dumps(run_cfg))
    other_cfg["settings"].update(action_repeat=1, sampler="vs")
    with pytest.raises(evaluate.EvaluateError, match=r"it records sampler uniform \(config.json: vs\).*action_repeat 4 \(config.json: 1\)"):
        evaluate.policy_settings(blob, other_cfg)
    env = TerrainNavEnv(6, preset="v4w", device="cpu", seed=2)
    act = evaluate.load_policy_actor(env, ck, evaluate.policy_settings(blob, run_cfg), blob)
    obs, actions = env.get_observations(), []
    for _ in range(9):
        a = act(obs, env).clone()
        actions.append(a)
        obs, _, _, _ = env.step(a)
    for k in (1, 2, 3, 5, 6, 7):
        assert torch.equal(actions[k], actions[4 * (k // 4)])
    assert not torch.equal(actions[4], actions[0]) and not torch.equal(actions[8], actions[4])  # new decisions
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--action-repeat", "2"]) == 2
    assert "--action-repeat 2 (the run's: 4)" in capsys.readouterr().err


def test_bad_arguments_give_clear_errors(tmp_path, capsys, vs_run):
    assert train.main(["--sampler", "curious"]) == 2
    assert "unknown sampler" in capsys.readouterr().err
    assert train.main(["--preset", "tank"]) == 2
    assert train.main(["--warm-start-steps", "-1"]) == 2
    assert train.main(["--goal-bonus", "-5"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert train.main(["--warm-start-teacher", "lookahead"]) == 2
    assert "needs --warm-start-steps" in capsys.readouterr().err
    assert train.main(["--action-repeat", "0"]) == 2
    assert "--action-repeat must be a positive integer" in capsys.readouterr().err
    assert train.main(["--action-repeat", "3", "--warm-start-steps", "10"]) == 2
    assert "cannot be combined with --action-repeat" in capsys.readouterr().err
    assert train.main(["--distributed", "--max-minutes", "5"]) == 2
    assert "cannot be combined with --distributed" in capsys.readouterr().err
    for flag, value, says in (("--eval-terrain", "rocks", "unknown evaluation terrain 'rocks'"), ("--eval-terrain", "test:10", "level 10 outside [0, 9]"),
                              ("--eval-terrain", "train:x", "must be an integer"), ("--easy-level", "100", "in [0, 99], got 100"), ("--easy-level", "-1", "got -1"),
                              ("--vs-alpha", "1.5", "must lie in [0, 1]"), ("--vs-beta", "-0.1", "non-negative"), ("--init-std", "0", "positive"), ("--learning-rate", "-0.001", "positive"), ("--desired-kl", "nan", "positive"),
                              ("--num-mini-batches", "0", "positive integer"), ("--num-learning-epochs", "-2", "positive integer")):
        assert train.main([flag, value]) == 2
        assert says in capsys.readouterr().err
    # an existing run is never overwritten without --overwrite
    before = (vs_run / "config.json").read_text()
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(vs_run)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (vs_run / "config.json").read_text() == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(other), "--overwrite"]) == 2
    assert (other / "notes.txt").read_text() == "mine"
    # --overwrite deletes a vwarp run only: not a folder with some other config.json, nor files put beside a run
    (other / "config.json").write_text('{"name": "my project"}')
    (other / "src").mkdir()
    (other / "src" / "main.c").write_text("int main;")
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(other), "--overwrite"]) == 2
    assert "a config.json that is not a vwarp run's; refusing to delete" in capsys.readouterr().err
    assert (other / "src" / "main.c").read_text() == "int main;" and (other / "notes.txt").read_text() == "mine"
    import shutil

    beside = tmp_path / "beside"
    shutil.copytree(vs_run, beside)
    (beside / "notes.txt").write_text("mine")
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(beside), "--overwrite"]) == 2
    assert "files a run does not write (notes.txt); refusing" in capsys.readouterr().err
    assert (beside / "notes.txt").read_text() == "mine" and train.latest_checkpoint(beside) is not None
    (beside / "notes.txt").unlink()
    assert train._prepare_run_dir(beside, resume=False, overwrite=True) is None  # a run alone: it may be replaced
    # and is set aside until the new run has started: put back if it fails to start (here: its build raises)
    import unittest.mock

    old_files = sorted(p.name for p in beside.rglob("*"))
    with unittest.mock.patch.object(train, "build", side_effect=MemoryError("out of memory")), pytest.raises(MemoryError):
        train.main(TINY + ["--iterations", "1", "--run-dir", str(beside), "--overwrite"])
    assert sorted(p.name for p in beside.rglob("*")) == old_files and "the old run is back" in capsys.readouterr().err
    assert not list(tmp_path.glob(".beside.replaced-*"))
    aside = train._set_aside_old_run(beside)  # a new run that started: the old one set aside is deleted
    assert aside.name.startswith(".beside.replaced-") and (aside / "config.json").is_file() and not beside.exists()
    beside.mkdir()
    (beside / "config.json").write_text("new")
    train._settle_old_run(beside, aside, started=True)
    assert not aside.exists() and (beside / "config.json").read_text() == "new"
    target, link = tmp_path / "target", tmp_path / "link"  # a run folder behind a symbolic link: emptied in place
    shutil.copytree(vs_run, target)
    link.symlink_to(target)
    assert train._set_aside_old_run(link) is None and link.is_symlink() and target.is_dir() and not any(target.iterdir())
    assert train.main(TINY + ["--run-dir", str(tmp_path / "none"), "--resume"]) == 2
    assert "holds no run" in capsys.readouterr().err
    # a resumed run keeps its settings: a flag that would change them is refused, not silently dropped
    assert train.main(TINY + ["--run-dir", str(vs_run), "--resume", "--num-envs", "8", "--learning-rate", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "--num-envs 8 (the run's: 16)" in err and "--learning-rate 0.1 (the run's: 0.0005)" in err
    assert train.main(TINY + ["--run-dir", str(vs_run), "--resume", "--sampler", "uniform"]) == 2
    assert "--sampler uniform (the run's: vs)" in capsys.readouterr().err
    assert train.main(TINY + ["--run-dir", str(vs_run), "--resume", "--relief-obs"]) == 2
    assert "--relief-obs True (the run's: False)" in capsys.readouterr().err
    assert train.main(TINY + ["--run-dir", str(vs_run), "--resume", "--num-mini-batches", "8"]) == 2
    assert "--num-mini-batches 8 (the run's: 16)" in capsys.readouterr().err
    assert train.main(TINY + ["--run-dir", str(vs_run), "--resume", "--eval-terrain", "train"]) == 2
    assert "--eval-terrain train (the run's: test)" in capsys.readouterr().err
    assert train.main(TINY + ["--iterations", "2", "--env-steps", "100"]) == 2
    assert "not both" in capsys.readouterr().err
    assert train.main(TINY + ["--sampler", "uniform", "--vs-alpha", "0.5"]) == 2
    assert "--sampler uniform has none" in capsys.readouterr().err
    # a rollout too small for PPO's minibatches is refused before --overwrite touches the run
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(vs_run), "--overwrite", "--num-envs", "1", "--steps-per-env", "2"]) == 2
    assert "cannot be cut into PPO's 16 minibatches" in capsys.readouterr().err and (vs_run / "config.json").read_text() == before
    # a damaged run directory: a clear message on resume; a checkpoint of another name is not taken for one

    broken = tmp_path / "broken"
    shutil.copytree(vs_run, broken)
    (broken / "checkpoints" / "model_final.pt").write_bytes(b"")
    assert train.latest_checkpoint(broken).name == train.latest_checkpoint(vs_run).name
    (broken / "config.json").write_text('{"settings": {"sampler": "vs",')
    assert train.main(TINY + ["--run-dir", str(broken), "--resume"]) == 2
    assert "is not a readable vwarp run configuration (JSONDecodeError" in capsys.readouterr().err
    cfg = json.loads((vs_run / "config.json").read_text())
    cfg["settings"]["world_size"] = 2  # a run of two processes resumed by one: its env-steps would go backwards
    (broken / "config.json").write_text(json.dumps(cfg))
    assert train.main(TINY + ["--run-dir", str(broken), "--resume"]) == 2
    assert "1 process(es) (the run's: 2" in capsys.readouterr().err
    del cfg["settings"]["world_size"]  # a run from before it was recorded: its metrics tell what they counted
    (broken / "config.json").write_text(json.dumps(cfg))
    rows = (broken / "metrics.csv").read_text().splitlines()
    head, last = rows[0].split(","), rows[-1].split(",")
    last[head.index("env_steps")] = str(2 * int(last[head.index("env_steps")]))
    (broken / "metrics.csv").write_text("\n".join(rows[:-1] + [",".join(last)]) + "\n")
    assert train.main(TINY + ["--run-dir", str(broken), "--resume"]) == 2
    assert "1 process(es) (the run's: 2" in capsys.readouterr().err
    (broken / "config.json").write_text(json.dumps({"settings": {"sampler": "vs", "colour": "red"}}))
    assert train.main(TINY + ["--run-dir", str(broken), "--resume"]) == 2
    assert "is not a readable vwarp run configuration (TypeError" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("mine")
    for rd in (afile, afile / "sub"):
        assert train.main(TINY + ["--iterations", "1", "--run-dir", str(rd), "--overwrite"]) == 2
        assert "is a file, not a directory" in capsys.readouterr().err
    assert afile.read_text() == "mine"


def test_interrupted_run_saves_a_checkpoint_to_resume_from(tmp_path, monkeypatch, capsys):
    """Ctrl-C during training: the last completed iteration is checkpointed and --resume goes on from it."""
    def one_iteration_then_ctrl_c(settings, env, runner, run_dir, start_iter, quiet=False):
        runner.learn(num_learning_iterations=1)
        raise KeyboardInterrupt

    run = tmp_path / "interrupted"
    monkeypatch.setattr(train, "train_loop", one_iteration_then_ctrl_c)
    assert train.main(TINY + ["--iterations", "5", "--run-dir", str(run)]) == 130
    err = capsys.readouterr().err
    assert "interrupted after iteration 0" in err and "--resume --iterations 4" in err  # the 4 of 5 left
    assert load_checkpoint(run / "checkpoints" / "model_0.pt")["iter"] == 0
    assert train.latest_checkpoint(run).name == "model_0.pt"
    # interrupted once training is over (in the final evaluation): nothing left to train, evaluate instead
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(tmp_path / "interrupted_late")]) == 130
    assert "before the final evaluation" in capsys.readouterr().err
    # interrupted before any iteration: nothing saved, and the advice given works
    monkeypatch.setattr(train, "train_loop", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    run2 = tmp_path / "interrupted_early"
    assert train.main(TINY + ["--iterations", "5", "--run-dir", str(run2)]) == 130
    assert "--overwrite" in capsys.readouterr().err and train.latest_checkpoint(run2) is None
    assert train.main(TINY + ["--iterations", "5", "--run-dir", str(run2)]) == 2
    assert "saved no checkpoint" in capsys.readouterr().err


def test_interrupt_inside_an_update_saves_the_last_completed_iteration(tmp_path, monkeypatch, capsys):
    """Ctrl-C after a PPO update changed the weights but before rsl-rl counted the iteration: the checkpoint
    holds the weights (and optimiser) as iteration 0 left them, not the half-finished iteration 1's."""
    seen = {}

    def interrupted_in_second_update(settings, env, runner, run_dir, start_iter, quiet=False):
        update, calls = runner.alg.update, []

        def update_then_ctrl_c():
            out = update()
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            seen["after_0"] = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
            seen["opt_steps_0"] = [int(st["step"]) for st in runner.alg.optimizer.state_dict()["state"].values()]
            return out

        runner.alg.update = update_then_ctrl_c
        try:
            runner.learn(num_learning_iterations=2)
        finally:
            seen["live"] = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}

    run = tmp_path / "mid_update"
    monkeypatch.setattr(train, "train_loop", interrupted_in_second_update)
    assert train.main(TINY + ["--iterations", "5", "--run-dir", str(run)]) == 130
    assert "interrupted after iteration 0" in capsys.readouterr().err
    blob = load_checkpoint(run / "checkpoints" / "model_0.pt")
    assert blob["iter"] == 0
    assert any(not torch.equal(seen["live"][k], seen["after_0"][k]) for k in seen["after_0"])  # the second update did change them
    for k, v in seen["after_0"].items():
        assert torch.equal(blob["actor_state_dict"][k], v), k
    assert [int(st["step"]) for st in blob["optimizer_state_dict"]["state"].values()] == seen["opt_steps_0"]


def test_distributed_resume_records_the_restart_levels(vs_run):
    """In a multi-process run the envs record no draws themselves; the levels they restart on after a
    checkpoint load are recorded by the runner (as at the start of a run), so staleness counts them."""
    env, runner = train.build(train.TrainSettings(**json.loads((vs_run / "config.json").read_text())["settings"]), None)
    env.record_draws = False
    runner.is_distributed = True  # one process: the all-gathers are the identity
    saved = load_checkpoint(vs_run / "checkpoints" / "model_2.pt")["sampler"]
    runner.load(str(vs_run / "checkpoints" / "model_2.pt"))
    assert int(env.sampler.stats()["episodes_sampled"].sum()) == int(saved["episodes_sampled"].sum()) + env.num_envs


def test_wall_time_budget_shortens_training(tmp_path, capsys):
    """--max-minutes: after the first chunk the remaining iterations are cut to what fits the budget (here
    none), and the run still ends with its checkpoint, summary and final evaluation; a CPU run that names
    no iteration count gets the default budget, one that does, or runs on a GPU, none. (The run also uses
    ``--lr-schedule fixed``: its rate survives the updates; and a warm start from the lookahead planner.)"""
    run = tmp_path / "budget"
    assert train.main(TINY + ["--sampler", "uniform", "--iterations", "9", "--max-minutes", "0.0005", "--run-dir", str(run), "--lr-schedule", "fixed", "--learning-rate", "3e-4",
                              "--warm-start-steps", "3", "--warm-start-teacher", "lookahead", "--num-mini-batches", "2", "--num-learning-epochs", "3"]) == 0
    settings = json.loads((run / "config.json").read_text())["settings"]
    algorithm = json.loads((run / "config.json").read_text())["rsl_rl"]["algorithm"]  # what rsl-rl's PPO was built with
    assert (settings["num_mini_batches"], algorithm["num_mini_batches"], algorithm["num_learning_epochs"]) == (2, 2, 3)
    assert settings["warm_start_teacher"] == "lookahead" and settings["warm_start_steps"] == 3
    assert f"cloned the lookahead planner from {3 * settings['num_envs']} samples" in capsys.readouterr().err
    assert [r["iteration"] for r in _rows(run)] == ["3"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"] == 3 and summary["easy"]["policy"]["trials"] == 4
    assert json.loads((run / "config.json").read_text())["settings"]["max_minutes"] == 0.0005
    assert train.latest_checkpoint(run).name == "model_2.pt"
    # the fixed schedule kept the given rate through the PPO updates (adaptive would have moved it)
    ck = torch.load(train.latest_checkpoint(run), weights_only=True)
    assert [g["lr"] for g in ck["optimizer_state_dict"]["param_groups"]] == [3e-4]
    assert json.loads((run / "config.json").read_text())["rsl_rl"]["algorithm"]["schedule"] == "fixed"
    budget = lambda argv, gpu=False: train.budget_minutes(train.parse_args(argv), gpu)
    assert budget([]) == train.CPU_DEFAULT_MINUTES and budget(["--max-minutes", "3"]) == 3.0
    assert budget(["--iterations", "150"]) is None and budget(["--env-steps", "1000"]) is None and budget([], gpu=True) is None
    assert budget(["--resume", "--run-dir", "x"]) is None


@pytest.mark.parametrize("relief_obs", [False, True])
def test_warm_start_clones_straight_to_goal(relief_obs):
    """After cloning, the actor's deterministic actions on observations it has not seen match the
    straight-to-goal rule (they did not before), and the action noise is the requested one; also for an actor that
    reads the relief group besides the paper's observation (it failed with a missing "relief" key)."""
    from vwarp.learn.warmstart import clone_teacher

    settings = train.TrainSettings(preset="v4w", num_envs=16, device="cpu", steps_per_env=8, relief_obs=relief_obs)
    env, runner = train.build(settings, None)
    actor = runner.alg.actor

    def gap():
        obs = env.get_observations()
        with torch.no_grad():
            return float((actor(obs) - train.straight_to_goal(obs, env)).abs().mean())

    before = gap()
    info = clone_teacher(runner, env, train.straight_to_goal, steps=24, updates=300, std=0.3)
    for _ in range(5):  # new states the regression did not see
        env.step(train.straight_to_goal(env.get_observations(), env))
    after = gap()
    assert info["samples"] == 16 * 24 and info["loss_last"] < 0.1 * info["loss_first"]
    assert before > 0.3 and after < 0.1, (before, after)
    assert torch.allclose(actor.distribution.std_param, torch.full_like(actor.distribution.std_param, 0.3))
    with pytest.raises(ValueError, match="positive"):
        clone_teacher(runner, env, train.straight_to_goal, steps=0)


def test_help_states_real_defaults_only(capsys):
    """--help appends a default only where there is one (no "(default: None)" noise)."""
    with pytest.raises(SystemExit):
        train.parse_args(["--help"])
    out = capsys.readouterr().out
    assert "(default: None)" not in out and "(default: False)" not in out
    assert "(default: vs)" in out  # --sampler


def test_throughput_benchmark_rollout_follows_rsl_rl(monkeypatch):
    """benchmarks/train_throughput.py times rsl-rl's own rollout loop: it steps the envs, leaves the
    storage empty, and raises as rsl-rl does when the env returns a non-finite reward."""
    import sys

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    sys.modules.pop("train_throughput", None)
    import train_throughput

    settings = train.TrainSettings(preset="v4w", num_envs=8, device="cpu", steps_per_env=4)
    env, runner = train.build(settings, None)
    before = env.episode_length_buf.clone()
    train_throughput.rollout(runner, env, 3)
    assert torch.equal(env.episode_length_buf, before + 3)  # no episode of 3 steps ends from the start pose
    assert runner.alg.storage.step == 0 and runner.alg._step == 0
    step = env.step

    def nan_reward(actions):
        obs, rewards, dones, extras = step(actions)
        return obs, torch.full_like(rewards, float("nan")), dones, extras

    monkeypatch.setattr(env, "step", nan_reward)
    with pytest.raises(ValueError, match="NaN or Inf"):
        train_throughput.rollout(runner, env, 2)


def test_budget_pieces_follow_a_machine_that_slows_down():
    """learn_within_budget re-estimates in short pieces when the budget may bind: a machine that halves
    its speed mid-chunk overruns by at most one iteration's misestimate (one call for the whole chunk
    would overrun by 30 s of 80); without a budget the chunk is one call."""
    clock = {"t": 0.0, "n": 0, "calls": 0}

    def learn(k):
        clock["calls"] += 1
        for _ in range(k):
            clock["t"] += 1.0 if clock["n"] < 30 else 2.0
            clock["n"] += 1

    now = lambda: clock["t"]
    assert train.learn_within_budget(learn, 50, None, None, now) == (50, 1.4) and clock["calls"] == 1
    clock.update(t=0.0, n=0, calls=0)
    learn(20)  # the first chunk, 1 s per iteration; 80 s of a 100 s budget left
    done, per = train.learn_within_budget(learn, 80, 1.0, lambda: 100.0 - clock["t"], now)
    assert per == 2.0 and 100.0 <= clock["t"] <= 101.0 and done == clock["n"] - 20 == 45, (done, clock)
    assert clock["calls"] > 3 and train.BUDGET_PIECE == 10


def test_own_encoder_file_is_used_by_training_and_evaluation(tmp_path, capsys):
    """--encoder PATH: the run records the file, its checkpoints the file's SWAE id, and evaluate loads the same
    file (a policy's latent must come from the encoder it was trained with)."""
    from vwarp import evaluate
    from vwarp.encoders.swae import load_pretrained, save_encoder

    enc = load_pretrained("v4w")
    with torch.no_grad():
        next(enc.parameters()).mul_(1.01)  # another encoder: another id
    path = tmp_path / "my_swae.pt"
    meta = save_encoder(enc, path, {k: v for k, v in enc.meta.items() if k not in ("id", "format", "latent_dim", "channels", "pixels")})
    assert meta["id"] != load_pretrained("v4w").meta["id"]
    run = tmp_path / "own_encoder"
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(run), "--encoder", str(path)]) == 0
    assert json.loads((run / "config.json").read_text())["settings"]["encoder"] == str(path.resolve())
    assert load_checkpoint(train.latest_checkpoint(run))["meta"]["swae_id"] == meta["id"]
    capsys.readouterr()
    assert evaluate.main(["--policy", str(run), "--trials", "2", "--device", "cpu", "--terrain", "test"]) == 0
    assert "policy (vs)" in capsys.readouterr().out
    from vwarp import view  # the viewer's policy envs, of any size, see the run's encoder too

    app = view.build_app(view.parse_args(["--run", str(run), "--port", "0", "--no-record", "--episodes", "2"]))
    try:
        assert [e.encoder.meta["id"] for e in (next(iter(app._live_envs.values())), app._live_env(3, 0, True))] == [meta["id"]] * 2
    finally:
        app.stop()
    # resumed without repeating --preset: the file is checked against the run's preset (v4w), not the flag's default
    no_preset = [a for a in TINY if a not in ("--preset", "v4w")]
    assert train.main(no_preset + ["--run-dir", str(run), "--resume", "--iterations", "1", "--encoder", str(path)]) == 0
    # the file retrained or replaced since: resume refuses the checkpoint instead of going on with other latents
    with torch.no_grad():
        next(enc.parameters()).mul_(1.01)
    save_encoder(enc, path, {k: v for k, v in meta.items() if k not in ("id", "format", "latent_dim", "channels", "pixels")})
    before = sorted(p.name for p in (run / "checkpoints").iterdir())
    capsys.readouterr()
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--iterations", "1"]) == 2
    assert f"trained with the SWAE encoder {meta['id']}" in capsys.readouterr().err
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before
    # an encoder of other patches is refused before the run directory is made
    odd = tmp_path / "relative_swae.pt"
    save_encoder(enc, odd, {**{k: v for k, v in meta.items() if k not in ("id", "format", "latent_dim", "channels", "pixels")}, "normalisation": "relative"})
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(tmp_path / "odd"), "--encoder", str(odd)]) == 2
    assert "'relative' patches" in capsys.readouterr().err and not (tmp_path / "odd").exists()
    path.unlink()
    assert evaluate.main(["--policy", str(run), "--trials", "2", "--device", "cpu"]) == 2
    assert "no SWAE encoder file at" in capsys.readouterr().err
    # refused up front: a missing file, an encoder of the other preset
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(tmp_path / "x"), "--encoder", str(path)]) == 2
    assert "--encoder: no SWAE encoder file" in capsys.readouterr().err
    from vwarp.encoders.swae import weights_path

    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(tmp_path / "y"), "--encoder", str(weights_path("hmmwv"))]) == 2
    assert "is an encoder of preset 'hmmwv', not 'v4w'" in capsys.readouterr().err


def test_training_on_a_map_file(tmp_path, capsys, monkeypatch):
    """--train-map: the levels run from flat ground to the file's map (shifted to its lowest point), the run
    records the file with its SHA-256, the final easy evaluation and the viewer use the same map, resume
    refuses a changed file, and map flags without --train-map (or with --resume) or a map too small for the
    task are refused before a run directory is made."""
    from vwarp.terrain import load_map, rock_testbed, save_map

    rock = rock_testbed("v4w", seed=11, nx=81, ny=41)
    survey = rock.heights.astype(np.float64) + 512.25  # a survey's heights above sea level
    from vwarp.terrain import ElevationMap

    dem = tmp_path / "site.tif"
    save_map(ElevationMap(survey.astype(np.float32), rock.size_x, rock.size_y), dem)
    run = tmp_path / "on_map"
    from vwarp.terrain import MapFile

    loads = []
    real_load = MapFile.load
    monkeypatch.setattr(MapFile, "load", lambda self: loads.append(self.path) or real_load(self))
    assert train.main(TINY + ["--iterations", "1", "--run-dir", str(run), "--train-map", str(dem), "--easy-level", "12"]) == 0
    assert loads == [str(dem.resolve())]  # read once, by the training env: the final evaluation uses the env's own levels
    rec = json.loads((run / "config.json").read_text())["settings"]["train_map"]
    assert rec["path"] == str(dem.resolve()) and rec["extent"] == pytest.approx([rock.size_x, rock.size_y], rel=1e-12)
    import hashlib

    assert rec["sha256"] == hashlib.sha256(dem.read_bytes()).hexdigest()
    settings = train.TrainSettings(**json.loads((run / "config.json").read_text())["settings"])
    ts = train.build(settings, None)[0].terrain  # what training drove on
    assert ts.num_levels == 100
    expected = load_map(dem).heights - load_map(dem).heights.min()
    np.testing.assert_array_equal(ts.rugged_map.heights, expected)
    np.testing.assert_allclose(ts.level_map(30).heights, 30 / 99 * expected, atol=1e-5)  # Eq. 1 with a flat I_0 at 0
    assert float(ts.rugged_map.heights.min()) == 0.0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["easy"]["terrain"] == str(dem.resolve()) and summary["easy"]["policy"]["trials"] == 4 and summary["easy"]["level"] == 12
    out = capsys.readouterr().out
    assert f"Easy training level 12 of {dem.resolve()}" in out and f"Evaluation terrain {dem.resolve()}, level 99" in out
    # the periodic evaluation drove on the map at full relief (level 99), not on the rock test terrain
    assert summary["test"]["terrain"] == str(dem.resolve()) and summary["test"]["level"] == 99
    from vwarp.viewer.plots import read_metrics

    assert read_metrics(run)["eval_terrain"] == "site.tif:99"  # what the viewer's curve is labelled with
    from vwarp import view

    for source in (["--run", str(run)], ["--checkpoint", str(train.latest_checkpoint(run))]):
        app = view.build_app(view.parse_args(source + ["--port", "0", "--no-record", "--episodes", "2"]))
        try:
            np.testing.assert_array_equal(app.terrain.rugged_map.heights, expected)
        finally:
            app.stop()
    from vwarp import evaluate  # --terrain train:30 of a map run: level 30 of its map, as the final evaluation

    assert evaluate.main(["--policy", str(run), "--terrain", "train:30", "--trials", "4", "--device", "cpu", "--json", str(tmp_path / "e.json")]) == 0
    ev = json.loads((tmp_path / "e.json").read_text())
    assert ev["terrain"] == f"{dem.resolve()}:30"
    # the same trials as the final periodic evaluation: the policy's roll and pitch statistics to the last digit
    for spec, recorded in (("train:99", summary["test"]["policy"]), ("train:12", summary["easy"]["policy"])):
        assert evaluate.main(["--policy", str(run), "--terrain", spec, "--trials", "4", "--device", "cpu", "--json", str(tmp_path / "e.json")]) == 0
        ev = json.loads((tmp_path / "e.json").read_text())
        assert (ev["successes"], ev["roll_mean"], ev["pitch_mean"]) == (recorded["successes"], recorded["roll_mean"], recorded["pitch_mean"]), spec
    assert evaluate.main(["--policy", str(run), "--terrain", "test", "--trials", "4", "--device", "cpu", "--json", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["roll_mean"] != summary["test"]["policy"]["roll_mean"]  # the check can tell the terrains apart
    # no --terrain: the run's own evaluation terrain (its map at level 99), and --compare's planner drives the same map
    assert evaluate.main(["--policy", str(run), "--trials", "4", "--device", "cpu", "--compare", "op", "--json", str(tmp_path / "e.json")]) == 0
    ev = json.loads((tmp_path / "e.json").read_text())
    assert ev["terrain"] == ev["compare"]["terrain"] == f"{dem.resolve()}:99" and ev["roll_mean"] == summary["test"]["policy"]["roll_mean"]
    assert evaluate.main(["--planner", "op", "--terrain", str(dem), "--preset", "v4w", "--trials", "4", "--device", "cpu", "--json", str(tmp_path / "op.json")]) == 0
    assert ev["compare"]["roll_mean"] == json.loads((tmp_path / "op.json").read_text())["roll_mean"]  # OP on the map file itself
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--iterations", "1"]) == 0
    # refused: a changed file on resume; map flags with --resume or without --train-map; a map smaller than the course
    save_map(ElevationMap((survey + 1.0).astype(np.float32), rock.size_x, rock.size_y), dem)
    capsys.readouterr()
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--iterations", "1"]) == 2
    assert "changed since it was recorded" in capsys.readouterr().err
    assert train.main(TINY + ["--run-dir", str(run), "--resume", "--train-map", str(dem)]) == 2
    assert "cannot change it" in capsys.readouterr().err
    assert train.main(TINY + ["--run-dir", str(tmp_path / "a"), "--extent", "3,1"]) == 2
    assert "--extent describe the map file of --train-map" in capsys.readouterr().err
    save_map(rock_testbed("v4w", seed=1, nx=9, ny=9, size_x=1.0, size_y=1.0), tmp_path / "small.tif")
    assert train.main(TINY + ["--run-dir", str(tmp_path / "b"), "--train-map", str(tmp_path / "small.tif")]) == 2
    assert "too small for the v4w course" in capsys.readouterr().err and not (tmp_path / "b").exists()
    assert train.main(TINY + ["--run-dir", str(tmp_path / "c"), "--train-map", str(tmp_path / "missing.npy")]) == 2
    assert "no such file" in capsys.readouterr().err and not (tmp_path / "c").exists()
    assert train.main(TINY + ["--run-dir", str(run), "--overwrite", "--train-map", str(tmp_path / "missing.npy")]) == 2
    assert "no such file" in capsys.readouterr().err and train.latest_checkpoint(run) is not None  # the run is kept


def test_paper_table_resume_continues_runs_with_a_checkpoint(tmp_path, monkeypatch):
    """paper_table.py --resume hands every run that has a checkpoint to vwarp.train --resume (not --overwrite), reuses
    nothing, and trains a fresh run where none exists; without --resume a finished run is reused untouched."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import paper_table as P

    from vwarp import train as vtrain

    calls = []
    monkeypatch.setattr(vtrain, "main", lambda argv: calls.append(list(argv)) or 0)
    finished = tmp_path / "hmmwv_vs_s0"
    (finished / "checkpoints").mkdir(parents=True)
    (finished / "summary.json").write_text("{}")
    monkeypatch.setattr(vtrain, "latest_checkpoint", lambda d: (d / "checkpoints" / "model_9.pt") if d == finished else None)
    args = P.parse_args(["--methods", "VS", "--seeds", "0", "1", "--runs-dir", str(tmp_path), "--iterations", "5", "--planners"])
    P.train_runs(args, log=lambda *_: None)
    assert len(calls) == 1 and "--resume" not in calls[0] and "--seed" in calls[0] and calls[0][calls[0].index("--seed") + 1] == "1"
    calls.clear()
    P.train_runs(P.parse_args(["--methods", "VS", "--seeds", "0", "1", "--runs-dir", str(tmp_path), "--iterations", "5", "--planners", "--resume"]),
                 log=lambda *_: None)
    by_seed = {c[c.index("--seed") + 1]: c for c in calls}
    assert set(by_seed) == {"0", "1"}
    assert "--resume" in by_seed["0"] and "--overwrite" not in by_seed["0"] and by_seed["0"][by_seed["0"].index("--iterations") + 1] == "5"
    assert "--resume" not in by_seed["1"]


def test_paper_table_refuses_bad_arguments_before_training(tmp_path, monkeypatch, capsys):
    """paper_table.py checks names, counts, the terrain, MPPI's options and the output folder before it trains
    anything (a typo is one line at the start, not a traceback after hours); --quick keeps an explicit --trials."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import paper_table as P

    from vwarp import train as vtrain

    calls = []
    monkeypatch.setattr(vtrain, "main", lambda argv: calls.append(list(argv)) or 0)
    afile = tmp_path / "afile"
    afile.write_text("mine")
    base = ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--methods", "VS", "--seeds", "0"]
    for extra, says in ((["--planners", "bogus"], "--planners: unknown 'bogus'"), (["--trials", "0"], "--trials must be a positive integer"),
                        (["--terrain", "bogus"], "--terrain: unknown terrain 'bogus'"), (["--mppi-opt", "samples=-3"], "--mppi-opt: samples must be a positive integer"),
                        (["--mppi-opt", "samplez=3"], "--mppi-opt: unknown option(s) samplez"), (["--seeds", "0", "0"], "--seeds names one more than once"),
                        (["--methods", "VS", "vs"], "--methods names one more than once"), (["--out", str(afile)], "is a file, not a directory")):
        assert P.main(base + extra) == 2
        err = capsys.readouterr().err
        assert says in err and err.startswith("error: ") and "Traceback" not in err
    assert calls == [] and afile.read_text() == "mine"
    assert P.resolve_defaults(P.parse_args(["--quick", "--trials", "50"])).trials == 50
    assert P.resolve_defaults(P.parse_args(["--quick"])).trials == 4 and P.resolve_defaults(P.parse_args([])).trials == 50


def test_train_tiles_setting_reaches_terrain_and_task(tmp_path):
    s = train.TrainSettings(preset="hmmwv", train_tiles=3)
    t = s.task()
    assert (t.centre_spread_x, t.centre_spread_y) == (31.5, 31.5)  # one paper map either side of the centre
    assert train.TrainSettings(preset="hmmwv").task().centre_spread_x == 0.0
    ts = s.train_terrain("cpu")
    assert (ts.size_x, ts.size_y) == pytest.approx((94.5, 94.5))
    from vwarp.env.task import task_const

    task_const(t, 4.0, 0.5, 0.1, ts.size_x, ts.size_y)  # the spread layout fits the field
    assert s.train_terrain_name() == "train (3 x 3 tiles)" and train.TrainSettings().train_terrain_name() == "train"
    assert train.main(["--train-tiles", "0", "--run-dir", str(tmp_path / "run")]) != 0
    assert not (tmp_path / "run").exists()


def test_a_tiled_run_is_evaluated_and_viewed_on_its_own_field(tmp_path):
    """A run trained with --train-tiles: evaluate's ``train`` terrain (and --compare's planner beside it) and the
    viewer's are its tiled field, not the single map; the test terrain stays the test terrain."""
    from vwarp import view
    from vwarp.evaluate import EvaluateError, build_terrain, run_evaluation
    from vwarp.terrain import named_terrain

    run = tmp_path / "tiled"
    assert train.main(TINY + ["--iterations", "1", "--train-tiles", "2", "--easy-trials", "2", "--run-dir", str(run)]) == 0
    field = named_terrain("train", "v4w", device="cpu", tiles=2)
    single = named_terrain("train", "v4w", device="cpu")
    info = run_evaluation(policy=str(run), terrain="train:30", trials=2, device="cpu")
    assert info["terrain"] == "train (2 x 2 tiles):30" and info["train_tiles"] == 2
    base = run_evaluation(planner="op", terrain=info["terrain_spec"], train_tiles=info["train_tiles"], trials=2, device="cpu", preset="v4w")
    assert base["terrain"] == info["terrain"]
    ts, level, _ = build_terrain("train:30", "v4w", "cpu", train_tiles=2)
    assert level == 30 and (ts.size_x, ts.size_y) == pytest.approx((field.size_x, field.size_y)) and ts.size_x == pytest.approx(2 * single.size_x)
    np.testing.assert_array_equal(ts.rugged_map.heights, field.rugged_map.heights)
    assert run_evaluation(policy=str(run), terrain="test", trials=1, device="cpu")["terrain"] == "test:4"
    with pytest.raises(EvaluateError, match="brings its own"):
        run_evaluation(policy=str(run), train_tiles=2, trials=1, device="cpu")
    for terrain, want in (("train", field), ("test", named_terrain("test", "v4w", device="cpu"))):
        app = view.build_app(view.parse_args(["--run", str(run), "--terrain", terrain, "--port", "0", "--no-record", "--episodes", "2"]))
        try:
            np.testing.assert_array_equal(app.terrain.rugged_map.heights, want.rugged_map.heights)
        finally:
            app.stop()


def test_select_on_keeps_the_best_checkpoint_on_the_selection_terrain(tmp_path):
    """--select-on val: every periodic evaluation is repeated on the validation terrain, selection.csv records it, and
    model_best.pt is the checkpoint of the first evaluation with the most successes there (across a resume too)."""
    run = tmp_path / "sel"
    args = TINY + ["--eval-every", "1", "--select-on", "val", "--run-dir", str(run)]
    assert train.main(args + ["--iterations", "2"]) == 0
    # the two chunks of one call write one TensorBoard event file, closed with both iterations' scalars in it
    events = list(run.glob("events.out.tfevents.*"))
    assert len(events) == 1
    assert _scalar_steps(events[0], "Optimizer/learning_rate") == [0, 1]
    assert train.main(args + ["--iterations", "2", "--resume"]) == 0
    with (run / "selection.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    succ = [int(r["select_successes"]) for r in rows]
    best_it = int(rows[succ.index(max(succ))]["iteration"])
    for k, r in enumerate(rows):  # every row names the first of the best so far
        upto = succ[: k + 1]
        assert int(r["best_iteration"]) == int(rows[upto.index(max(upto))]["iteration"])
    # the test-terrain column is the metrics' own evaluation of the same policy
    assert [int(r["test_successes"]) for r in rows] == [int(r["test_successes"]) for r in _rows(run)]
    best = json.loads((run / "summary.json").read_text())["best"]
    assert (best["iteration"], best["successes"], best["terrain"]) == (best_it, max(succ), "val:4")
    assert load_checkpoint(run / "checkpoints" / "model_best.pt")["iter"] == best_it - 1
    assert train.latest_checkpoint(run).name == "model_3.pt"  # the best is not taken for the latest
    assert train.main(TINY + ["--select-on", "nowhere", "--run-dir", str(tmp_path / "bad")]) != 0
    # the selection's trials: 4 x --eval-trials by default, fixed for the run (its choice compares counts)
    assert {int(r["select_trials"]) for r in rows} == {16} and best["trials"] == 16
    assert json.loads((run / "config.json").read_text())["settings"]["select_trials"] == 16
    assert train.main(args + ["--iterations", "1", "--resume", "--select-trials", "8"]) == 2
    assert train.main(TINY + ["--select-trials", "8", "--run-dir", str(tmp_path / "no_select")]) == 2
    assert not (tmp_path / "no_select").exists()
    # a run from before the setting selected on its --eval-trials (4 here): that is its value on resume
    cfg = json.loads((run / "config.json").read_text())
    del cfg["settings"]["select_trials"]
    (run / "config.json").write_text(json.dumps(cfg))
    assert train.main(args + ["--iterations", "1", "--resume", "--select-trials", "16"]) == 2
    assert train.main(args + ["--iterations", "1", "--resume", "--select-trials", "4"]) == 0
    with (run / "selection.csv").open() as f:
        assert int(list(csv.DictReader(f))[-1]["select_trials"]) == 4


def test_runner_keeps_an_external_log_writer_open_across_chunks(tmp_path):
    """rsl-rl finishes its writer at the end of every learn(): vwarp's runner keeps a W&B/Neptune-style LogWriter open
    across learn() chunks, finishes it once in close_log_writer, and an interrupted learn() aborts and closes it."""
    from rsl_rl.utils.log_writer import LogWriter

    class Recorder(LogWriter):
        def __init__(self):
            self.calls = []

        def add_scalar(self, tag, scalar_value, global_step):
            self.calls.append(("scalar", global_step))

        def stop(self):
            self.calls.append(("stop", None))

        def abort(self):
            self.calls.append(("abort", None))

        def close(self):
            self.calls.append(("close", None))

    settings = train.TrainSettings(preset="v4w", num_envs=8, steps_per_env=4, device="cpu", num_mini_batches=1, num_learning_epochs=1)
    with contextlib.redirect_stdout(io.StringIO()):
        env, runner = train.build(settings, tmp_path)
        rec = runner.logger.writer = Recorder()
        runner._log_writer_open = True
        runner.learn(num_learning_iterations=1)
        runner.learn(num_learning_iterations=1)
    ends = [c for c, _ in rec.calls if c != "scalar"]
    assert ends == [] and {s for c, s in rec.calls if c == "scalar"} == {0, 1}  # both chunks logged, nothing finished
    runner.close_log_writer()
    assert [c for c, _ in rec.calls if c != "scalar"] == ["stop", "close"] and runner.logger.writer is None
    runner.close_log_writer()  # nothing open: nothing happens
    rec2 = runner.logger.writer = Recorder()
    runner._log_writer_open = True
    env.step = lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt)  # interrupted inside the rollout
    with pytest.raises(KeyboardInterrupt), contextlib.redirect_stdout(io.StringIO()):
        runner.learn(num_learning_iterations=1)
    assert [c for c, _ in rec2.calls] == ["abort", "close"] and runner.logger.writer is None


def _scalar_steps(path, tag: str) -> list[int]:
    """The steps at which the TensorBoard event file ``path`` holds scalar ``tag``."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    return [e.step for e in EventFileLoader(str(path)).Load() if any(v.tag == tag for v in e.summary.value)]


def test_checkpoint_selector_keeps_the_first_best_across_calls(tmp_path):
    """CheckpointSelector with a scripted evaluator: scores 2, 2, 1 then, in a new selector on the same run (a resume),
    2, 3 -> best iterations 1, 1, 1, 1, 5; the checkpoint is written only when the score strictly improves."""
    from types import SimpleNamespace

    (tmp_path / "checkpoints").mkdir()
    saved = []

    class Runner:
        def save(self, path):
            saved.append(Path(path).name)
            Path(path).write_text(str(len(saved)))

    def selector(scores):
        sel = train.CheckpointSelector.__new__(train.CheckpointSelector)
        it = iter(scores)
        sel.evaluator = lambda act: SimpleNamespace(successes=next(it), trials=4)
        sel.label, sel.run_dir, sel.path, sel._rng_devices = "val:4", tmp_path, tmp_path / "selection.csv", []
        sel.best = train.best_selection(tmp_path)
        return sel

    test_res = SimpleNamespace(successes=0, trials=4)
    a = selector([2, 2, 1])
    for i in (1, 2, 3):
        a(Runner(), None, i, 10 * i, test_res)
    b = selector([2, 3])
    assert b.best["iteration"] == 1  # read back from selection.csv
    for i in (4, 5):
        b(Runner(), None, i, 10 * i, test_res)
    with (tmp_path / "selection.csv").open() as f:
        assert [int(r["best_iteration"]) for r in csv.DictReader(f)] == [1, 1, 1, 1, 5]
    assert saved == ["model_best.pt.partial", "model_best.pt.partial"]
    assert (tmp_path / "checkpoints" / "model_best.pt").read_text() == "2" and not (tmp_path / "checkpoints" / "model_best.pt.partial").exists()
    assert b.summary()["iteration"] == 5 and b.summary()["successes"] == 3
    # a run carried on without its model_best.pt: the choice starts afresh and writes the file again
    (tmp_path / "checkpoints" / "model_best.pt").unlink()
    c = selector([1])
    assert c.best is None
    c(Runner(), None, 6, 60, test_res)
    assert (tmp_path / "checkpoints" / "model_best.pt").read_text() == "3" and c.summary()["iteration"] == 6
    d = selector([])  # a later resume reads back the fresh choice, not the older rows' higher score
    assert d.best["iteration"] == 6 and d.best["successes"] == 1
    # a run selected on another trial count before (a run from before --select-trials, resumed with other
    # --eval-trials): success rates compare, not counts: 3 of 16 (0.19) does not beat 1 of 4 (0.25), 5 of 16 does
    e = selector([])
    e.evaluator = lambda act, it=iter([3, 5]): SimpleNamespace(successes=next(it), trials=16)
    e(Runner(), None, 7, 70, test_res)
    assert e.best["iteration"] == 6
    e(Runner(), None, 8, 80, test_res)
    assert e.best["iteration"] == 8 and (e.best["successes"], e.best["trials"]) == (5, 16)


def test_paper_table_evaluates_the_chosen_checkpoint(tmp_path, monkeypatch):
    """paper_table.py --checkpoint best evaluates each run's model_best.pt (and refuses a run without one); latest, the
    default, hands over the run directory."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import paper_table as P

    from vwarp import evaluate as E
    from vwarp.eval.trials import metrics_from_trajectories

    seen = []

    def fake(policy=None, method=None, **kw):
        seen.append(policy)
        return {"result": metrics_from_trajectories(method, np.array([True]), np.array([5.0]), [np.array([1.0])], [np.array([1.0])]), "checkpoint": policy}

    monkeypatch.setattr(E, "run_evaluation", fake)
    monkeypatch.setattr(E, "result_json", lambda info: {})
    run = tmp_path / "hmmwv_vs_s0"
    (run / "checkpoints").mkdir(parents=True)
    for choice, expected in (("latest", str(run)), ("best", str(run / "checkpoints" / "model_best.pt"))):
        args = P.parse_args(["--planners", "--checkpoint", choice])
        if choice == "best":
            with pytest.raises(SystemExit, match="model_best"):
                P.evaluate_all(args, {"VS": [run]}, log=lambda *_: None)
            (run / "checkpoints" / "model_best.pt").write_text("x")
        res = P.evaluate_all(args, {"VS": [run]}, log=lambda *_: None)
        assert seen[-1] == expected and res["VS"][0]["checkpoint"] == expected
