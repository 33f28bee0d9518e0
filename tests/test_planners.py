"""Planners (OP, NP, WMVCT, MPPI, lookahead) and the Table I metrics, on the CPU device.

Scenarios: flat ground (OP must always arrive); one tall rock whose footprint reaches the straight line
from start to goal (OP drives into it, NP's column rule steers past); the v4w test terrain's evaluation
level (MPPI with K = 16 rollouts and the lookahead over three steering offsets beat OP); reproducibility of a whole evaluation for a fixed seed.
"""

import math

import numpy as np
import pytest
import torch

from vwarp.env.nav_env import TerrainNavEnv
from vwarp.env.task import task_config
from vwarp.eval.trials import metrics_from_trajectories, run_trials
from vwarp.planners import PLANNERS, make_planner
from vwarp.planners.naive import NaivePlanner, column_directions
from vwarp.terrain import NAMED_TERRAINS, ElevationMap, TerrainSet, flat, named_terrain


# ---------------------------------------------------------------------------------------------- metrics
def test_metrics_from_trajectories_hand_computed():
    r = metrics_from_trajectories("m", [True, False, True], [2.0, 20.0, 3.0], [[1, 2, 3], [4], [5, 6]], [[0, 0, 0], [10], [2, 2]])
    assert (r.trials, r.successes) == (3, 2)
    assert r.time_mean == pytest.approx(2.5) and r.time_std == pytest.approx(0.5)  # population std of {2, 3}
    assert r.time_var == pytest.approx(0.25)
    assert r.roll_mean == pytest.approx(3.5)
    assert r.roll_var == pytest.approx(17.5 / 6)  # (2.5^2 + 1.5^2 + 0.5^2 + 0.5^2 + 1.5^2 + 2.5^2) / 6
    # pitch {0, 0, 0, 10, 2, 2}: mean 14/6, var = mean(x^2) - mean^2 = 108/6 - (14/6)^2
    assert r.pitch_mean == pytest.approx(14 / 6) and r.pitch_var == pytest.approx(108 / 6 - (14 / 6) ** 2)
    none = metrics_from_trajectories("m", [False], [20.0], [[1.0]], [[1.0]])
    assert none.successes == 0 and math.isnan(none.time_mean) and math.isnan(none.time_std)


class ScriptedEnv:
    """A stand-in env whose trials follow a script: per env, the end step, outcome and |roll|, |pitch| (deg)."""

    def __init__(self, script, max_len=10):
        self.script = script
        self.num_envs = len(script)
        self.device = torch.device("cpu")
        self.max_episode_length = max_len
        self.dt = 0.1
        self.t = 0
        n = self.num_envs
        self.last_rpy = torch.zeros(n, 3)
        self.timeout_buf = torch.zeros(n, dtype=torch.bool)
        self.flipped_buf = torch.zeros(n, dtype=torch.bool)

    def get_observations(self):
        return {"policy": torch.zeros(self.num_envs, 66)}

    def step(self, actions):
        self.t += 1
        n = self.num_envs
        done = torch.zeros(n, dtype=torch.bool)
        succ = torch.zeros(n, dtype=torch.bool)
        self.timeout_buf.zero_()
        self.flipped_buf.zero_()
        for e, (end, outcome, roll, pitch) in enumerate(self.script):
            if self.t <= end:
                self.last_rpy[e, 0] = math.radians(roll[self.t - 1])
                self.last_rpy[e, 1] = -math.radians(pitch[self.t - 1])
            else:  # a later episode after the automatic reset: must not count
                self.last_rpy[e, :2] = math.radians(80.0)
            if self.t == end or (self.t > end and (self.t - end) % 3 == 0):
                done[e] = True
                succ[e] = outcome == "success"
                self.timeout_buf[e] = outcome == "timeout"
                self.flipped_buf[e] = outcome == "flipped"
        return self.get_observations(), torch.zeros(n), done.long(), {"success": succ}


def test_run_trials_on_scripted_trajectories():
    script = [
        (3, "success", [10, 20, 30], [1, 2, 3]),
        (5, "flipped", [5, 5, 5, 5, 90], [0, 0, 0, 0, 0]),
        (10, "timeout", [0] * 10, [4] * 10),
        (4, "success", [2, 2, 2, 2], [1, 1, 1, 1]),
    ]
    res = run_trials(ScriptedEnv(script), lambda obs, env: torch.zeros(env.num_envs, 2), "scripted")
    assert res.outcomes == ["success", "flipped", "timeout", "success"]
    assert res.successes == 2 and res.trials == 4
    assert res.time_mean == pytest.approx(0.35) and res.time_std == pytest.approx(0.05)
    rolls = np.array([10, 20, 30, 5, 5, 5, 5, 90] + [0] * 10 + [2, 2, 2, 2], float)
    pitches = np.array([1, 2, 3, 0, 0, 0, 0, 0] + [4] * 10 + [1, 1, 1, 1], float)
    assert res.roll_mean == pytest.approx(rolls.mean(), rel=1e-5) and res.roll_var == pytest.approx(rolls.var(), rel=1e-4)
    assert res.pitch_mean == pytest.approx(pitches.mean(), rel=1e-5) and res.pitch_var == pytest.approx(pitches.var(), rel=1e-4)


# ---------------------------------------------------------------------------------------------- scenarios
def _rock_terrain(radius=1.1, height=2.0, offset=1.1):
    """A 31.5 x 15 m flat map with one steep rock (super-ellipsoid, exponent 4) centred at (0, offset), m."""
    sx, sy, nx, ny = 31.5, 15.0, 151, 73
    gx, gy = np.meshgrid(np.linspace(-sx / 2, sx / 2, nx), np.linspace(-sy / 2, sy / 2, ny), indexing="ij")
    r = np.hypot(gx, gy - offset) / radius
    h = np.where(r < 1, height * np.clip(1 - r**4, 0, None) ** 0.25, 0.0).astype(np.float32)
    m = ElevationMap(h, sx, sy)
    return TerrainSet.from_maps(flat(sx, sy, nx, ny), m, num_levels=2, device="cpu")


STRAIGHT = dict(layout="course", course_half_length=10.5, course_half_width=0.0, start_heading_noise=0.0)


def test_op_reaches_goal_on_flat_ground():
    fm = flat(3.1, 1.3, 63, 27)
    ts = TerrainSet.from_maps(fm, fm, num_levels=2, device="cpu")
    env = TerrainNavEnv(12, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=1, seed=7)
    res = run_trials(env, make_planner("op"), "op")
    assert res.successes == res.trials == 12, res.outcomes
    # 2.4 m at up to 1 m/s, with up to 15 deg of initial heading error and 0.25 m success radius
    assert 2.0 < res.time_mean < 3.5


def test_np_passes_a_rock_that_stops_op():
    """The rock (2 m tall, radius 1.1 m) touches the start-goal line: OP's left wheels hit it and it stalls;
    NP sees the rock in the centre/left columns of its patch and steers right past it."""
    ts = _rock_terrain()
    task = task_config("hmmwv", **STRAIGHT)
    out = {}
    for name in ("op", "np"):
        env = TerrainNavEnv(2, preset="hmmwv", terrain=ts, device="cpu", encoder=False, fixed_level=1, seed=1, task=task)
        out[name] = run_trials(env, make_planner(name), name)
    assert out["np"].successes > out["op"].successes, (out["np"].outcomes, out["op"].outcomes)
    assert out["np"].successes == 2


def test_np_column_rule():
    """Hand-made patches: the column most level with the robot wins; ties go to low variance, then the goal side."""
    dirs = column_directions()
    np.testing.assert_allclose(np.degrees(dirs), [-57.89, -38.00, 0.0, 38.00, 57.89], atol=0.01)
    # ground under the robot (centre pixels) at 0; changes start 2 rows ahead of it (rows 34..63)
    p = torch.zeros(4, 1, 64, 64)
    p[0, 0, 34:, 26:38] = 1.0  # obstacle ahead: the other four tie (flat) -> the one nearest the goal (+ left)
    p[1, 0, 34:, 13:] = 1.0  # only the rightmost column is level
    p[2, 0, 34:, 0:13] = 0.3
    p[2, 0, 35::2, 51:64] = 0.6  # rows alternate 0 / 0.6: the same mean 0.3, a higher variance
    p[2, 0, 34:, 13:51] = 1.0
    goal = torch.tensor([0.5, 0.5, 0.0, 0.0])  # rad, to the left
    col = NaivePlanner().choose_columns(p, goal)
    assert col[0].item() == 3  # the +38 deg column, next to the blocked centre on the goal's side
    assert col[1].item() == 0
    assert col[2].item() == 0  # tie on the mean broken by the lower variance
    assert col[3].item() == 2  # flat everywhere: straight ahead (the goal is straight ahead)


def test_planners_return_finite_actions_in_range():
    ts = named_terrain("test", "v4w", device="cpu")
    lvl = NAMED_TERRAINS["test"].eval_level
    for name in PLANNERS:
        env = TerrainNavEnv(3, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=lvl, seed=3)
        opts = {"samples": 4, "horizon": 3} if name == "mppi" else {}
        pl = make_planner(name, **opts)
        obs = env.get_observations()
        for _ in range(6):
            a = pl(obs, env)
            assert a.shape == (3, 2) and a.dtype == torch.float32 and a.device == env.device, name
            assert torch.isfinite(a).all() and (a.abs() <= 1.0).all(), (name, a)
            obs, *_ = env.step(a)


def test_evaluation_is_reproducible():
    from vwarp.evaluate import run_evaluation

    for name, opts in (("np", {}), ("mppi", {"samples": 6, "horizon": 4})):
        a = run_evaluation(planner=name, preset="v4w", trials=3, seed=5, device="cpu", planner_options=opts)["result"]
        b = run_evaluation(planner=name, preset="v4w", trials=3, seed=5, device="cpu", planner_options=opts)["result"]
        # (repr: a method with no success has NaN times, which == never matches)
        assert repr(a) == repr(b), name
    c = run_evaluation(planner="op", preset="v4w", trials=3, seed=6, device="cpu")["result"]
    d = run_evaluation(planner="op", preset="v4w", trials=3, seed=5, device="cpu")["result"]
    assert c != d  # the seed does change the trials


def test_mppi_beats_op_on_rugged_terrain():
    """v4w test terrain, evaluation level (rocks up to ~0.28 m): OP flips on about half the trials, MPPI with 16 rollouts
    of 2 s in the full simulator arrives in most of them and does not flip. 16 trials (8 made the margin a matter of
    float-level changes: session 29's (the rotation matrix, the friction's lerps) took one 8-trial draw from 7/8 to 5/8,
    while over seeds 3-8 both kernels gave MPPI 38 of 48 against OP's 17). Measured at seed 12345: OP 7 (7 flipped), MPPI 13 (none flipped;
    the kernel before the matrix: 15)."""
    ts = named_terrain("test", "v4w", device="cpu")
    lvl = NAMED_TERRAINS["test"].eval_level
    res = {}
    for name, opts in (("op", {}), ("mppi", {"samples": 16})):
        env = TerrainNavEnv(16, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=lvl, seed=12345)
        res[name] = run_trials(env, make_planner(name, **opts), name)
    assert res["mppi"].successes >= res["op"].successes + 4, (res["mppi"].outcomes, res["op"].outcomes)
    assert res["mppi"].successes >= 11
    # it arrives by not flipping (its cost's flip term). The mean roll is no measure here: it runs over every
    # step, and OP's flipped trials end early (MPPI's was the lower before the brake reaction; 10.99 vs 10.39 deg after)
    assert res["mppi"].outcomes.count("flipped") < res["op"].outcomes.count("flipped")


def test_lookahead_beats_op_and_reduces_to_it():
    """v4w test terrain, evaluation level: trying steering offsets of -0.6 / 0 / +0.6 for 1 s (3 s rollouts in
    the full simulator) every second gets 7 of 8 trials through where OP gets 2 (measured; seeds 1, 2: 8 and 8
    against 3 and 3; session 16's kernel). With the zero offset alone it never deviates, so it drives exactly as OP."""
    ts = named_terrain("test", "v4w", device="cpu")
    lvl = NAMED_TERRAINS["test"].eval_level
    res = {}
    for name, opts in (("op", {}), ("lookahead", {}), ("zero", {"offsets": (0.0,)})):
        env = TerrainNavEnv(8, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=lvl, seed=12345)
        res[name] = run_trials(env, make_planner("op" if name == "op" else "lookahead", **opts), name)
    assert res["lookahead"].successes >= res["op"].successes + 2, (res["lookahead"].outcomes, res["op"].outcomes)
    assert res["lookahead"].successes >= 6
    assert res["zero"].outcomes == res["op"].outcomes and res["zero"].time_mean == res["op"].time_mean


@pytest.mark.parametrize(
    "opts, message",
    [({"offsets": (0.3, -0.3)}, "include 0"), ({"offsets": "0.3,x"}, "numbers"), ({"hold": 2.0, "horizon": 1.0}, "hold"), ({"every": 0.0}, "every"), ({"margin": -1.0}, "margin")],
)
def test_lookahead_refuses_bad_options(opts, message):
    with pytest.raises(ValueError, match=message):
        make_planner("lookahead", **opts)
    assert make_planner("lookahead", offsets="-0.5,0,0.5").offsets == (-0.5, 0.0, 0.5)


def test_planner_option_types_are_named():
    """A command-line value of the wrong kind is refused with the option's name, not a TypeError from deep inside."""
    import numpy as np

    for name, opts, says in (("op", {"kp": "abc"}, "option kp of planner 'op' must be a number"), ("mppi", {"samples": 2.5}, "must be an integer"),
                             ("lookahead", {"horizon": True}, "must be a number")):
        with pytest.raises(ValueError, match=says):
            make_planner(name, **opts)
    assert make_planner("mppi", samples=np.int64(8), lam=np.float32(0.5)).options()["samples"] == 8


@pytest.mark.parametrize("name, opts", [("lookahead", {}), ("mppi", {"samples": 6, "horizon": 4}), ("mppi", {"samples": 5, "horizon": 3})])
def test_a_trial_does_not_depend_on_the_others_in_its_batch(name, opts):
    """The first three trials drive the same actions in a batch of three and in a batch of eight (the same start/goal
    draws): the planners keep one decision clock for all envs, and MPPI restarts its noise stream from (seed, update
    count) at every update. (Before, a trial ending anywhere in the batch re-timed every env's decisions, and MPPI's
    noise depended on the number of envs: the actions parted within the first seconds. K * H = 15 checks that each env
    draws whole blocks of torch's CPU generator, which fills 16 numbers at a time.)"""
    ts = named_terrain("test", "v4w", device="cpu")
    lvl = NAMED_TERRAINS["test"].eval_level
    actions = {}
    for n in (3, 8):
        # (seed 2024: another trial ends 15 steps in, long before the first three do)
        env = TerrainNavEnv(n, preset="v4w", terrain=ts, device="cpu", encoder=False, fixed_level=lvl, seed=2024)
        planner, seen, restarts = make_planner(name, **opts), [], []

        def act(obs, env, planner=planner, seen=seen, restarts=restarts):
            if seen and bool((env.episode_length_buf[3:] == 0).any()):
                restarts.append(len(seen))  # one of the other trials ended and its env started again
            a = planner(obs, env)
            seen.append(a[:3].clone())
            return a

        res = run_trials(env, act, name)
        actions[n] = (torch.stack(seen), res.outcomes[:3], restarts)
    (a3, out3, _), (a8, out8, restarts) = actions[3], actions[8]
    assert out3 == out8
    steps = min(len(a3), len(a8))
    assert restarts and restarts[0] < steps - 10  # the event that moved the others' decisions happened
    assert torch.equal(a3[:steps], a8[:steps])


@pytest.mark.parametrize(
    "name, opts, says",
    [("np", {"speed": float("nan")}, "speed"), ("wmvct", {"speed": 5.0}, "speed"), ("wmvct", {"limit_deg": float("nan")}, "limit_deg"),
     ("op", {"kp": float("inf")}, "kp"), ("mppi", {"substep": 0.0}, "substep"), ("lookahead", {"kp": float("nan")}, "kp")],
)
def test_non_finite_or_out_of_range_options_are_refused(name, opts, says):
    """Before: NP took a NaN speed (failing later in the env, the option unnamed), WMVCT clamped speed 5 to 1 and with a
    NaN limit picked full left lock, an infinite gain passed, MPPI's substep 0 silently meant the env's."""
    with pytest.raises(ValueError, match=says):
        make_planner(name, **opts)


@pytest.mark.parametrize("terrain, preset, recorded", [("test", "hmmwv", 14), ("val", "hmmwv", 13), ("test", "v4w", 15)])
def test_the_evaluation_terrains_keep_their_calibration(terrain, preset, recorded):
    """The test and validation terrains' heights are calibrated so that straight-to-goal succeeds in about the paper's
    14 of 50 trials (``vwarp.terrain.named``); a physics change that moves it (as sessions 15-18 moved hmmwv's from
    12 to 6) shows here, and the terrain is then recalibrated. Recorded: the evaluation's 50 trials (seed 12345),
    session 22's kernel (the CPU device is deterministic, so the same physics gives the same count); a move by more
    than 2 of 50 is a change of the terrain's difficulty worth recalibrating for."""
    from vwarp.evaluate import run_evaluation

    res = run_evaluation(planner="op", preset=preset, terrain=terrain, trials=50, device="cpu")["result"]
    assert abs(res.successes - recorded) <= 2, (terrain, preset, res.successes, res.outcomes)
