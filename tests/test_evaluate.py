"""``python -m vwarp.evaluate``: the Table I row, the JSON and rollout files, terrain specs, policies, bad input."""

import json
import math

import numpy as np
import pytest
import torch

from vwarp import evaluate as E
from vwarp.eval.rollouts import load_rollouts

KEYS = {"method", "trials", "successes", "time_mean", "time_std", "roll_mean", "roll_var", "pitch_mean", "pitch_var"}


def _run(argv, capsys):
    rc = E.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_planner_json_and_rollouts(tmp_path, capsys):
    js, npz = tmp_path / "op.json", tmp_path / "op.npz"
    rc, out, err = _run(["--planner", "op", "--preset", "v4w", "--trials", "6", "--device", "cpu", "--json", str(js), "--save-rollouts", str(npz)], capsys)
    assert rc == 0, err
    assert "Success" in out and "op " in out
    d = json.loads(js.read_text())
    assert KEYS <= set(d)
    assert d["method"] == "op" and d["trials"] == 6 and d["terrain"] == "test:4" and d["preset"] == "v4w"
    assert f"{d['successes']}/6" in out
    r = load_rollouts(npz)  # the viewer's format (vwarp.rollout), validated on load
    F, N = r.pos.shape[:2]
    assert N == 6 and r.actions.shape == (F - 1, 6, 2) and r.rewards.shape == (F - 1, 6) and r.wheels.shape == (F, 6, 4, 7)
    assert r.method == "op" and r.preset == "v4w" and r.heights.shape == (1, 311, 131) and r.height_levels.tolist() == [4]
    np.testing.assert_allclose(r.pos[0, :, 0], -1.2, atol=1e-4)  # the v4w course starts at x = -1.2 m
    assert list(r.outcome) == d["outcomes"]
    ok = r.outcome == "success"
    assert ok.sum() == d["successes"]
    times = []
    for e in range(N):
        L = r.length[e]
        assert r.valid[: L + 1, e].all() and not r.valid[L + 1 :, e].any() and r.done[L - 1, e]
        if ok[e]:  # the last recorded pose is the one that reached the goal (before the env's reset)
            assert np.linalg.norm(r.pos[L, e, :2] - r.goal[e]) <= r.success_radius + 1e-4
            times.append(L * r.dt)
    if times:
        assert np.mean(times) == pytest.approx(d["time_mean"], abs=1e-5)
    roll = np.concatenate([np.abs(np.degrees(r.rpy[1 : r.length[e] + 1, e, 0])) for e in range(N)])
    assert roll.mean() == pytest.approx(d["roll_mean"], rel=1e-4)  # the file agrees with the metrics
    assert np.isfinite(r.speed).all() and (np.abs(r.actions) <= 1).all()


def test_a_file_replaced_by_rename_is_checked_in_its_folder():
    """A rollout is written to a temporary file and renamed over the old one: what counts is the folder's write access,
    not the existing file's (Linux /proc: an existing file in a folder nothing is created in)."""
    from vwarp.cli import output_file_error

    assert "cannot write in /proc" in output_file_error("/proc/version", "--save-rollouts", replace=True)
    assert "/proc/version cannot be written" in output_file_error("/proc/version", "--json")


def test_a_write_that_fails_after_the_trials_keeps_the_results(tmp_path, capsys, monkeypatch):
    """The output paths are checked before the trials; should a write still fail at the end (a full disk), the table
    and the JSON's content are printed, the error is one line and the exit code 1."""
    from vwarp.rollout import Rollout

    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Rollout, "save", no_space)
    monkeypatch.setattr(E.Path, "write_text", no_space)
    js = tmp_path / "op.json"
    rc, out, err = _run(["--planner", "op", "--preset", "v4w", "--trials", "2", "--device", "cpu", "--json", str(js), "--save-rollouts", str(tmp_path / "r.npz")], capsys)
    assert rc == 1 and "Traceback" not in err and not js.exists()
    assert "op " in out and json.loads(out[out.index("{"): out.rindex("}") + 1])["trials"] == 2
    assert f"error: cannot write --json {js} (No space left on device); its content is printed above" in err
    assert "error: cannot write --save-rollouts" in err


def test_map_file_terrain(tmp_path, capsys):
    h = np.zeros((63, 27), np.float32)
    h[30:33, 12:15] = 0.05
    f = tmp_path / "bump.npy"
    np.save(f, h)
    rc, out, err = _run(["--planner", "np", "--preset", "v4w", "--trials", "3", "--device", "cpu", "--terrain", str(f), "--extent", "3.1,1.3"], capsys)
    assert rc == 0, err
    assert "3/3" in out  # a 5 cm bump does not stop the naive planner


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--planner", "rrt"], "unknown planner 'rrt'"),
        (["--planner", "op", "--terrain", "train:abc"], "level after ':' must be an integer"),
        (["--planner", "op", "--terrain", "test:10"], "level 10 outside [0, 9]"),
        (["--planner", "op", "--terrain", "no/such/map.png"], "unknown terrain 'no/such/map.png'"),
        (["--planner", "op", "--trials", "0"], "--trials must be a positive integer"),
        (["--planner", "op", "--preset", "tank"], "unknown preset 'tank'"),
        (["--planner", "mppi", "--planner-opt", "samplez=3"], "unknown option(s) samplez"),
        (["--planner", "mppi", "--planner-opt", "samples"], "KEY=VALUE"),
        (["--planner", "op", "--device", "cuda:7"], "unknown or unavailable device"),
        (["--policy", "no/such/run"], "no such run directory or checkpoint file"),
        (["--planner", "op", "--planner-opt", "kp=abc"], "option kp of planner 'op' must be a number, got 'abc'"),
        (["--policy", "no/such/run", "--planner-opt", "kp=2"], "does not apply to --policy"),
        (["--planner", "op", "--extent", "40,40"], "the named terrain 'test' has its own"),
        (["--planner", "op", "--json", "/"], "--json / is a directory"),
        (["--planner", "op", "--save-rollouts", "/"], "--save-rollouts / is a directory"),
        (["--planner", "op", "--json", f"{__file__}/x.json"], f"{__file__} is a file, not a directory"),
        (["--planner", "op", "--json", "/proc/vwarp.json"], "--json /proc/vwarp.json: cannot write in /proc"),  # (Linux) a folder nothing is written in
        (["--planner", "op", "--save-rollouts", "/proc/vwarp"], "--save-rollouts /proc/vwarp.npz: cannot write in /proc"),
    ],
)
def test_bad_input_is_reported_without_traceback(argv, message, capsys):
    rc, out, err = _run(argv + (["--device", "cpu"] if "--device" not in argv else []), capsys)
    assert rc == 2
    assert message in err and err.startswith("error: ")
    assert "Traceback" not in err + out


def test_map_file_errors(tmp_path, capsys):
    f = tmp_path / "m.npy"
    np.save(f, np.zeros((20, 20), np.float32))
    rc, _, err = _run(["--planner", "op", "--terrain", str(f), "--device", "cpu"], capsys)
    assert rc == 2 and "--extent SX,SY" in err
    rc, _, err = _run(["--planner", "op", "--terrain", str(f), "--extent", "10,10", "--device", "cpu"], capsys)
    assert rc == 2 and "too small for the hmmwv task" in err
    rc, _, err = _run(["--planner", "op", "--terrain", str(f), "--extent", "10,x", "--device", "cpu"], capsys)
    assert rc == 2 and "--extent must be two comma-separated numbers" in err
    png = tmp_path / "m.png"
    png.write_bytes(b"not a png")
    rc, _, err = _run(["--planner", "op", "--terrain", str(png), "--extent", "40,40", "--z-range", "0,5", "--device", "cpu"], capsys)
    assert rc == 2 and err.startswith("error: cannot load terrain") and "Traceback" not in err


def test_corrupt_and_empty_checkpoints(tmp_path, capsys):
    bad = tmp_path / "model_3.pt"
    bad.write_bytes(b"\x00garbage" * 100)
    rc, _, err = _run(["--policy", str(bad), "--device", "cpu"], capsys)
    assert rc == 2 and "corrupt" in err and "Traceback" not in err
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    rc, _, err = _run(["--policy", str(other), "--device", "cpu"], capsys)
    assert rc == 2 and "not a vwarp checkpoint" in err
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    rc, _, err = _run(["--policy", str(run), "--device", "cpu"], capsys)
    assert rc == 2 and "holds no checkpoints" in err


@pytest.fixture
def fresh_encoder(monkeypatch):
    """Stand in a small, randomly initialised SWAE encoder for the shipped weights (which may not exist yet)."""
    import vwarp.encoders.swae as S

    torch.manual_seed(0)
    enc = S.SWAEEncoder(channels=(4, 4, 4, 4, 4)).eval().requires_grad_(False)  # small: fast on the CPU
    monkeypatch.setattr(S, "load_pretrained", lambda preset="v4w", device="cpu": enc.to(device))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny convolutions: intra-op threads only add overhead (20x on a busy 2-core machine)
    yield enc
    torch.set_num_threads(threads)


def test_policy_from_run_directory(tmp_path, capsys, fresh_encoder):
    import contextlib
    import io

    from vwarp.train import TrainSettings, build

    s = TrainSettings(preset="v4w", num_envs=4, steps_per_env=4, device="cpu")
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    with contextlib.redirect_stdout(io.StringIO()):
        env, runner = build(s, None)
    (run / "config.json").write_text(json.dumps({"settings": s.__dict__}))
    runner.save(str(run / "checkpoints" / "model_0.pt"))
    js = tmp_path / "p.json"
    rc, out, err = _run(["--policy", str(run), "--trials", "3", "--device", "cpu", "--json", str(js)], capsys)
    assert rc == 0, err
    d = json.loads(js.read_text())
    assert d["method"] == "policy (vs)" and d["trials"] == 3 and d["preset"] == "v4w" and d["checkpoint"].endswith("model_0.pt")
    # the same checkpoint by file, and a preset that contradicts it
    rc, _, err = _run(["--policy", str(run / "checkpoints" / "model_0.pt"), "--trials", "2", "--device", "cpu"], capsys)
    assert rc == 0, err
    rc, _, err = _run(["--policy", str(run), "--preset", "hmmwv", "--device", "cpu"], capsys)
    assert rc == 2 and "differs from the policy's preset v4w" in err


def test_paired_comparison_sign_test():
    """Exact two-sided sign test on the discordant trials, against values worked by hand and a simulation."""
    from vwarp.eval import TrialResult, describe_paired, paired_comparison

    def result(outcomes):
        return TrialResult("x", len(outcomes), outcomes.count("success"), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, outcomes)

    s, f = "success", "timeout"
    # 8 trials only a reached, 2 only b, 5 both, 5 neither: p = 2 (C(10,0) + C(10,1) + C(10,2)) / 2^10
    a = result([s] * 8 + [f] * 2 + [s] * 5 + [f] * 5)
    b = result([f] * 8 + [s] * 2 + [s] * 5 + ["flipped"] * 5)
    r = paired_comparison(a, b)
    assert (r["a_only"], r["b_only"]) == (8, 2)
    assert r["p_value"] == pytest.approx(2 * (1 + 10 + 45) / 1024)
    assert paired_comparison(b, a)["p_value"] == pytest.approx(r["p_value"])
    assert describe_paired(r, "a", "b") == "8 trials only a reached, 2 only b; exact sign test p = 0.11 (not a significant difference)"
    assert describe_paired(paired_comparison(a, result([f] * 20)), "a", "b").endswith("13 trials only a reached, 0 only b; exact sign test p = 0.00024 (a significant difference at 5 %)")
    # an even split and no discordant trial at all: no evidence either way
    assert paired_comparison(result([s, f] * 3), result([f, s] * 3))["p_value"] == 1.0
    assert paired_comparison(a, a) == {"a_only": 0, "b_only": 0, "p_value": 1.0}
    # Monte Carlo: with fair coins, a split at least as uneven as 8:2 comes up with about that probability
    rng = np.random.default_rng(0)
    heads = rng.binomial(10, 0.5, size=200_000)
    assert np.mean(np.minimum(heads, 10 - heads) <= 2) == pytest.approx(r["p_value"], abs=0.005)
    # thousands of trials (no float overflow): the continuity-corrected normal approximation
    big = paired_comparison(result([s] * 1400 + [f] * 1500), result([f] * 1400 + [s] * 1500))
    assert (big["a_only"], big["b_only"]) == (1400, 1500)
    assert big["p_value"] == pytest.approx(math.erfc((100 - 1) / math.sqrt(2900) / math.sqrt(2)), abs=0.002)
    with pytest.raises(ValueError, match="same trials"):
        paired_comparison(a, result([s] * 3))
    with pytest.raises(ValueError, match="outcomes"):
        paired_comparison(a, TrialResult("y", 20, 10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_compare_with_a_planner_on_the_same_trials(tmp_path, capsys):
    """``--compare op`` runs straight-to-goal on the same trials: against itself every trial agrees; against
    another planner the paired counts follow the two outcome lists; an unknown planner is a clear error."""
    js = tmp_path / "same.json"
    rc, out, err = _run(["--planner", "op", "--compare", "op", "--preset", "v4w", "--trials", "6", "--device", "cpu", "--json", str(js)], capsys)
    assert rc == 0, err
    d = json.loads(js.read_text())
    assert d["compare"]["outcomes"] == d["outcomes"] and d["compare"]["time_mean"] == d["time_mean"]
    assert d["compare"]["paired"] == {"a_only": 0, "b_only": 0, "p_value": 1.0}
    assert "paired: 0 trials only op reached, 0 only op" in out
    js = tmp_path / "np.json"
    rc, out, err = _run(["--planner", "np", "--compare", "op", "--preset", "v4w", "--trials", "6", "--device", "cpu", "--json", str(js)], capsys)
    assert rc == 0, err
    d = json.loads(js.read_text())
    assert d["method"] == "np" and d["compare"]["method"] == "op" and d["compare"]["trials"] == 6
    a_only = sum(p == "success" and q != "success" for p, q in zip(d["outcomes"], d["compare"]["outcomes"]))
    b_only = sum(q == "success" and p != "success" for p, q in zip(d["outcomes"], d["compare"]["outcomes"]))
    assert (d["compare"]["paired"]["a_only"], d["compare"]["paired"]["b_only"]) == (a_only, b_only)
    rc, out, err = _run(["--planner", "op", "--compare", "nope", "--preset", "v4w", "--trials", "2", "--device", "cpu"], capsys)
    assert rc == 2 and "--compare: unknown planner 'nope'" in err and "Success" not in out  # refused before any trial
