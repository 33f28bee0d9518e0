"""Two CPU processes (gloo) under torchrun: identical policy parameters and sampler distribution on both ranks."""

import json
import os
import socket
import subprocess
import sys

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_ranks_stay_identical(tmp_path):
    run = tmp_path / "dist"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
        "-m", "vwarp.train", "--distributed", "--preset", "v4w", "--sampler", "vs", "--num-envs", "12", "--steps-per-env", "32",
        "--env-steps", "1536", "--eval-every", "2", "--eval-trials", "4", "--easy-trials", "4", "--device", "cpu", "--run-dir", str(run), "--quiet",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    r0 = json.loads((run / "rank0.json").read_text())
    r1 = json.loads((run / "rank1.json").read_text())
    assert r0["iteration"] == r1["iteration"] == 2  # --env-steps 1536 counts both ranks' envs: 2 x 12 x 32 per iteration
    assert r0["actor"] == r1["actor"] and r0["critic"] == r1["critic"]
    assert r0["torch_rng"] != r1["torch_rng"]  # each rank explores with noise of its own (the same noise made the ranks' data alike)
    # env-steps count every rank's envs: 2 iterations x 2 ranks x 12 envs x 32 steps (as rsl-rl's own counter)
    import csv

    with (run / "metrics.csv").open() as f:
        assert int(list(csv.DictReader(f))[-1]["env_steps"]) == 2 * 2 * 12 * 32
    q0, q1 = np.array(r0["q"]), np.array(r1["q"])
    np.testing.assert_array_equal(q0, q1)
    # the ranks simulated different episodes, and the curriculum learned from them
    assert np.abs(q0 - 1.0 / q0.size).max() > 1e-3
    # only rank 0 wrote the run
    assert (run / "metrics.csv").is_file() and (run / "checkpoints" / "model_1.pt").is_file()
    assert not any(p.name.startswith("events.out") for p in run.glob("rank1*"))


def test_other_ranks_wait_for_this_launchs_config(tmp_path, monkeypatch):
    """A rank other than 0 waits for a config.json of its own launch: an old run's (about to be replaced under
    --overwrite) or a half-written file does not count (rank 1 wrote its log into the old run before)."""
    from vwarp import train

    monkeypatch.setenv("MASTER_PORT", "29511")
    token = train.launch_token()
    cfg = tmp_path / "config.json"
    assert not train._config_ready(cfg, token)
    cfg.write_text(json.dumps({"settings": {}}))  # an old run's
    assert not train._config_ready(cfg, token) and train._config_ready(cfg, None)
    cfg.write_text('{"settings": {}, "launch": ')  # being written
    assert not train._config_ready(cfg, token)
    cfg.write_text(json.dumps({"settings": {}, "launch": token}))
    assert train._config_ready(cfg, token)
    monkeypatch.setenv("TORCHELASTIC_RESTART_COUNT", "1")  # an elastic restart of the same launch: another attempt
    assert not train._config_ready(cfg, train.launch_token())
    monkeypatch.setenv("TORCHELASTIC_RESTART_COUNT", "")
    assert train._config_ready(cfg, train.launch_token())
    monkeypatch.setenv("MASTER_PORT", "29512")  # another launch
    assert not train._config_ready(cfg, train.launch_token())
