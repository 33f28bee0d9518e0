"""Train a navigation policy with rsl-rl PPO and a level curriculum: ``python -m vwarp.train``.

Examples::

    python -m vwarp.train                                   # VertiSelector, hmmwv, CUDA if available
    python -m vwarp.train --sampler uniform --seed 1        # the paper's vanilla RL (VR)
    python -m vwarp.train --preset v4w --num-envs 256 --iterations 200 --run-dir runs/v4w_vs
    python -m vwarp.train --run-dir runs/v4w_vs --resume --iterations 100   # 100 more iterations
    python -m vwarp.train --train-map site_dem.tif --nodata-fill 0          # levels from flat ground to a survey

A run directory holds: ``config.json`` (the full configuration), rsl-rl's tensorboard logs,
``checkpoints/model_<it>.pt`` (policy, optimiser, sampler state, SWAE id; loadable with
``weights_only=True``), ``metrics.csv`` (env-steps, wall time, training success, periodic success on the
evaluation terrain (``--eval-terrain``: the test terrain, or a map run's map), the sampler's distribution q over levels), ``rsl_rl.log`` (rsl-rl's console output) and
``summary.json`` (the final evaluation). At the end it prints where everything is.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

SAMPLER_CHOICES = ("vs", "uniform", "manual")
PRESET_CHOICES = ("hmmwv", "v4w")


def _goal_bonus_error(v, name: str = "goal_bonus") -> str | None:
    """Why ``v`` is not a valid goal bonus (None when it is); ``name`` is how the message calls it."""
    return None if math.isfinite(v) and v >= 0 else f"{name} must be a non-negative number, got {v}"


@dataclass
class TrainSettings:
    """Everything a run needs; saved as ``config.json``."""

    sampler: str = "vs"
    preset: str = "hmmwv"
    num_envs: int = 64
    iterations: int = 60
    steps_per_env: int = 32
    seed: int = 0
    device: str = "cpu"
    eval_every: int = 10
    eval_trials: int = 50
    # the periodic evaluation's terrain: "test" (the paper's test terrain at its level 4), "test:<level>",
    # "train" (the training levels at level 99: with train_map the map itself) or "train:<level>"
    eval_terrain: str = "test"
    easy_level: int = 30
    easy_trials: int = 50
    warm_start_steps: int = 0  # >0: clone the warm-start teacher for this many control steps before PPO (vwarp.learn.warmstart)
    # the teacher of the warm start: "stg" (straight-to-goal) or "lookahead" (vwarp.planners.LookaheadPlanner: privileged,
    # it tries steering offsets in the simulator; the student sees only the policy's observation)
    warm_start_teacher: str = "stg"
    warm_start_std: float = 0.4
    learning_rate: float = 5e-4
    # rsl-rl's schedule: "adaptive" scales the rate by 1.5 per minibatch towards a KL of desired_kl (within
    # 1e-5..1e-2); "fixed" keeps learning_rate
    lr_schedule: str = "adaptive"
    desired_kl: float = 0.01
    entropy_coef: float = 0.005
    # rsl-rl's; the command line picks PPO_UPDATE by device (and runs before it recorded these trained with 4 x 5)
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    gamma: float = 0.99
    lam: float = 0.95
    init_std: float = 0.8
    reward_scale: float = 0.01
    score_kind: str = "gae"
    vs_alpha: float = 0.1
    vs_beta: float = 0.1
    vs_rank_form: str = "temperature"
    save_interval: int = 20
    encoder_precision: str = "auto"  # "auto": bf16 on CUDA and on CPUs with native bf16, else fp32 (vwarp.encoders.swae.resolve_precision)
    check_for_nan: bool = True
    obs_normalization: bool = True
    # asymmetric actor-critic: the critic also reads the env's "privileged" group (goal distance, time
    # left, roll, pitch, level weight); the actor keeps the paper's observation. False: the paper's critic.
    privileged_critic: bool = False
    # beyond the paper: actor and critic also read the env's "relief" group (the patch's height range in m,
    # which the min-max normalised patch hides). False: the paper's 18-d observation.
    relief_obs: bool = False
    # beyond the paper: actor and critic also read the env's "height_scan" group (the patch averaged over 8 x 8 cells,
    # in m relative to the patch centre: vwarp.env.height_scan), a metric view of the terrain ahead that the
    # observation probe found to carry over to new rock layouts better than the latent. False: the paper's observation.
    height_scan_obs: bool = False
    # beyond the paper: the policy decides every this many control steps (0.1 s each) and its action is held in between
    # (TerrainNavEnv's action_repeat; evaluation holds it with vwarp.eval.trials.held_actor). One env-step of such a run
    # is that many control steps. 1: the paper's 10 Hz decisions.
    action_repeat: int = 1
    # beyond the paper: "goal" makes the actor residual over straight-to-goal (vwarp.learn.policy.GoalPriorNet):
    # its action mean is the network's output plus steering 3 x heading error at full speed. None: the paper's.
    action_prior: str | None = None
    # the number of processes of a distributed run (their envs all count in env-steps); None: a run from before it
    # was recorded
    world_size: int | None = 1
    # the SWAE encoder file the policy sees the terrain through (python -m vwarp.encoders.swae --out PATH);
    # None: the preset's shipped one. Stored as an absolute path; evaluate and view load the same file.
    encoder: str | None = None
    # reward for reaching the goal (unscaled). The paper's Table II has none; the authors' code, which
    # produced the paper's numbers, pays 3000. Without it success is worth no more than the progress
    # it took, and a CPU default run reached 5/20 on the easy level against 11/20 with it (RESULTS.md,
    # "Learning on the CPU: the goal bonus"). None: the task's own value (0).
    goal_bonus: float | None = 3000.0
    # wall-time budget of the training loop (min; None: none): the last chunk of iterations is shortened to
    # fit (train_loop). A CPU run with no --iterations / --env-steps gets CPU_DEFAULT_MINUTES.
    max_minutes: float | None = None
    # beyond the paper: the training levels run from flat ground to this map file instead of the synthetic
    # rock testbed (vwarp.terrain.MapFile.to_dict(): path, extent, how it was read, SHA-256; levels as
    # vwarp.terrain.map_terrain). None: the named "train" set. A new run on a map evaluates on it ("train", level 99)
    # unless eval_terrain says otherwise.
    train_map: dict | None = None
    # beyond the paper: end a training episode as stuck once the car has not come 0.5 m closer to the goal than its
    # best so far for this many seconds, charged the discounted cost of staying stuck to the timeout (vwarp.env.task).
    # 0: off (the paper's episodes). Evaluation always keeps the paper's 20 s episodes.
    stuck_end: float = 0.0
    # beyond the paper: the training levels' rugged map is a rock field of train_tiles x train_tiles layouts of the
    # paper's recipe (vwarp.terrain.named_terrain's tiles), each episode's start/goal circle centred at a random point
    # of it, so that the policy meets many rock layouts, not one. 1: the paper's single map.
    train_tiles: int = 1
    # beyond the paper: at every periodic evaluation also evaluate on this terrain (same spec as eval_terrain, e.g.
    # "val": the test recipe on another rock layout) and keep the checkpoint that did best there as
    # checkpoints/model_best.pt (selection.csv, summary.json "best"). None: off.
    select_on: str | None = None
    # trials of each evaluation on select_on (start/goal pairs of seed 12345, as the periodic evaluation's). None: the
    # run's eval_trials (runs from before the setting). Fixed for a run, so that its evaluations score the same trials.
    select_trials: int | None = None

    def _tile_spread(self) -> tuple[float, float]:
        """How far (m) an episode's layout may be shifted from the field's centre in x and y (0 for one tile)."""
        from .terrain import ROCK_PRESETS

        base = ROCK_PRESETS[self.preset]
        return 0.5 * (self.train_tiles - 1) * base.size_x, 0.5 * (self.train_tiles - 1) * base.size_y

    def task(self):
        """The env's :class:`vwarp.env.task.TaskConfig` for these settings (the preset's, with the goal bonus)."""
        from .env.task import task_config

        t = task_config(self.preset)
        if self.train_tiles > 1:
            sx, sy = self._tile_spread()
            t = t.replace(centre_spread_x=sx, centre_spread_y=sy)
        if self.stuck_end:
            # PPO discounts by gamma per env-step, i.e. per action_repeat control steps; the charge counts control steps
            # (gamma ** 1.0 is gamma exactly)
            per_control_step = float(self.gamma) ** (1.0 / self.action_repeat)
            t = t.replace(reward=replace(t.reward, stuck_end_time=float(self.stuck_end), stuck_end_discount=per_control_step))
        if self.goal_bonus is None:
            return t
        err = _goal_bonus_error(self.goal_bonus)
        if err:
            raise ValueError(err)
        return t.replace(reward=replace(t.reward, goal_bonus=float(self.goal_bonus)))

    def train_terrain(self, device):
        """The training level set on ``device``: the named ``"train"`` set, or the levels of ``train_map``
        (``ValueError`` if that file is gone or changed since the run started)."""
        from .terrain import training_terrain

        return training_terrain(self.preset, device, self.train_map, self.train_tiles)

    def env_steps_per_iteration(self) -> int:
        """Env-steps of one PPO iteration over all processes (as ``metrics.csv`` counts them)."""
        return self.num_envs * self.steps_per_env * (self.world_size or 1)

    def eval_terrain_label(self) -> str:
        """How records name the periodic evaluation's terrain: ``"test"`` or ``"test:<level>"``, the training set's
        name (``"train"`` or the map file's path) with its level, e.g. ``"site.tif:99"``."""
        name, level = parse_eval_terrain(self.eval_terrain)
        if name != "train":
            return self.eval_terrain
        from .terrain import NAMED_TERRAINS

        return f"{self.train_terrain_name()}:{NAMED_TERRAINS['train'].eval_level if level is None else level}"

    def train_terrain_name(self) -> str:
        """How records name the training terrain: ``"train"`` (``"train (N x N tiles)"`` for a tiled field) or the map file's path."""
        from .terrain import training_terrain_name

        return training_terrain_name(self.train_map, self.train_tiles)

    def policy_encoder(self):
        """The frozen SWAE encoder of these settings (:func:`vwarp.encoders.swae.policy_encoder`) on their device."""
        import warp as wp

        from .encoders.swae import policy_encoder

        return policy_encoder(self.preset, self.encoder, device=wp.device_to_torch(wp.get_device(self.device)))

    def config_id(self) -> str:
        """Hash of the settings that fix the model and sampler shapes (resume must match them)."""
        key = json.dumps(dict(sampler=self.sampler, preset=self.preset, num_envs=self.num_envs, steps_per_env=self.steps_per_env), sort_keys=True)
        return hashlib.sha256(key.encode()).hexdigest()[:12]


#: PPO's (minibatches, epochs) per iteration by device, {on_gpu: ...}. On the CPU a rollout is 128 envs x 32 steps:
#: 16 minibatches of 256 samples, 10 passes (160 gradient steps, about the paper's 400 per 8,000 samples) gave 15 and 9
#: of 50 on the test terrain where rsl-rl's 4 x 5 gave 3 and 4 (benchmarks/RESULTS.md, session 19). On CUDA (16,384 envs,
#: 524,288 samples per rollout) rsl-rl's 4 x 5 until a lease measures more.
PPO_UPDATE = {False: (16, 10), True: (4, 5)}
#: Training wall-time budget (min) of a CPU run given neither --iterations, --env-steps nor --max-minutes:
#: 150 iterations take ~4 min on 2 cores with a bf16-capable CPU (AVX512-BF16/AMX) but took ~17 min in fp32 on a
#: 2.0 GHz Xeon without it; with this budget that machine trained 124 and the whole run took 12.5 min
#: (RESULTS.md, session 7); with the Warp kernels on both cores (session 9) it trained all 150 in ~12 min, before the
#: CPU's PPO update grew to PPO_UPDATE (twice the wall time on a bf16 machine: ~8 min, session 19).
CPU_DEFAULT_MINUTES = 12.0


def default_ppo_update(device: str) -> tuple[int, int]:
    """PPO's (minibatches, epochs) per iteration on ``device`` ("cpu", "cuda", "cuda:N"): :data:`PPO_UPDATE`."""
    return PPO_UPDATE[str(device).startswith("cuda")]


#: Iterations per ``learn()`` call in a chunk where the wall-time budget may bind (see :func:`train_loop`).
BUDGET_PIECE = 10

#: Teachers of the warm start (``--warm-start-teacher``) and how the log names them.
WARM_START_TEACHERS = {"stg": "straight-to-goal", "lookahead": "the lookahead planner"}

#: Values of settings added after the first runs, for configs that lack them (those runs trained so).
LEGACY_SETTINGS = {"world_size": None, "goal_bonus": None, "privileged_critic": False, "relief_obs": False, "height_scan_obs": False, "action_repeat": 1, "action_prior": None, "warm_start_teacher": "stg", "train_map": None, "eval_terrain": "test", "stuck_end": 0.0, "train_tiles": 1, "select_on": None, "select_trials": None}


def parse_eval_terrain(spec: str) -> tuple[str, int | None]:
    """``(set name, level or None)`` of a periodic-evaluation terrain spec ``test``, ``val``, ``train``, each optionally
    ``:<level>`` (None: the set's ``eval_level``); ``ValueError`` with what is accepted otherwise."""
    from .terrain import NAMED_TERRAINS

    name, colon, lv = str(spec).partition(":")
    if name not in NAMED_TERRAINS:
        raise ValueError(f"unknown evaluation terrain {spec!r}: expected test, val or train, each optionally :<level>")
    if not colon:
        return name, None
    try:
        level = int(lv)
    except ValueError:
        raise ValueError(f"bad evaluation terrain {spec!r}: the level after ':' must be an integer") from None
    n = NAMED_TERRAINS[name].num_levels
    if not 0 <= level < n:
        raise ValueError(f"bad evaluation terrain {spec!r}: level {level} outside [0, {n - 1}] of the {name!r} set")
    return name, level


def obs_groups(s: TrainSettings) -> dict:
    """rsl-rl's observation groups of actor and critic (env groups: see :mod:`vwarp.env.nav_env`)."""
    actor = ["policy"] + (["relief"] if s.relief_obs else []) + (["height_scan"] if s.height_scan_obs else [])
    return {"actor": actor, "critic": actor + ["privileged"] if s.privileged_critic else list(actor)}


def rsl_rl_config(s: TrainSettings) -> dict:
    """The rsl-rl training dict: CurriculumPPO with the paper's actor-critic (vwarp.learn.policy)."""
    return {
        "num_steps_per_env": s.steps_per_env,
        "save_interval": s.save_interval,
        "obs_groups": obs_groups(s),
        "algorithm": {
            "class_name": "vwarp.learn.ppo:CurriculumPPO",
            "learning_rate": s.learning_rate,
            "num_learning_epochs": s.num_learning_epochs,
            "num_mini_batches": s.num_mini_batches,
            "clip_param": 0.2,
            "gamma": s.gamma,
            "lam": s.lam,
            "value_loss_coef": 1.0,
            "entropy_coef": s.entropy_coef,
            "max_grad_norm": 1.0,
            "schedule": s.lr_schedule,
            "desired_kl": s.desired_kl,
            "score_kind": s.score_kind,
        },
        "actor": {
            "class_name": "vwarp.learn.policy:VertiSelectorModel",
            "obs_normalization": s.obs_normalization,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": s.init_std},
            **({"action_prior": s.action_prior} if s.action_prior else {}),
        },
        "critic": {"class_name": "vwarp.learn.policy:VertiSelectorModel", "obs_normalization": s.obs_normalization},
        "logger": "tensorboard",
        "check_for_nan": s.check_for_nan,
    }


def _rank_world() -> tuple[int, int]:
    """(rank, world size) from torchrun's environment variables ((0, 1) outside torchrun)."""
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


def default_device() -> str:
    """``"cuda:0"`` when Warp sees a GPU, else ``"cpu"``."""
    import warp as wp

    return "cuda:0" if wp.is_cuda_available() else "cpu"


def device_name(device: str) -> str:
    """The card or CPU that ``device`` (``"cpu"``, ``"cuda:0"``, ...) names, for records of where a figure was
    measured: e.g. ``"NVIDIA H100 80GB HBM3"`` or ``"CPU: Intel(R) Xeon(R) Processor @ 2.00GHz, 2 cores"``."""
    if str(device).startswith("cuda"):
        import warp as wp

        return wp.get_device(device).name
    import platform

    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:  # Linux; elsewhere platform's answer
        model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), model)
    return f"CPU: {model}, {os.cpu_count()} cores"


def parse_args(argv=None):
    from .cli import HelpFormatter, add_map_file_args

    ap = argparse.ArgumentParser(prog="python -m vwarp.train", description="Train a VertiSelector navigation policy (rsl-rl PPO).", formatter_class=HelpFormatter)
    ap.add_argument("--sampler", default=None, help=f"level sampler: one of {', '.join(SAMPLER_CHOICES)} (VertiSelector, vanilla RL, manual curriculum) (default: vs)")
    ap.add_argument("--preset", default=None, help=f"vehicle and terrain preset: one of {', '.join(PRESET_CHOICES)} (default: hmmwv)")
    ap.add_argument("--num-envs", type=int, default=None, help="parallel envs (default: 16384 on CUDA, 128 on CPU; with 65536 an H200 trains 1.2 M env-steps/s, 1.7x the rate at 16384)")
    ap.add_argument("--iterations", type=int, default=None, help=f"PPO iterations (default: 300 on CUDA, 150 on CPU within a {CPU_DEFAULT_MINUTES:g} min budget: ~8 min on 2 cores with the bf16 encoder; a 2-core fp32 machine stops earlier)")
    ap.add_argument("--env-steps", type=int, default=None, help="train for at least this many env-steps instead of --iterations (with --resume: this many more, as --iterations; under --distributed the env-steps of all processes)")
    ap.add_argument("--max-minutes", type=float, default=None, help=f"training wall-time budget (min): the last chunk of iterations is shortened so that training with its evaluations ends within it (default: none; on the CPU without --iterations/--env-steps {CPU_DEFAULT_MINUTES:g})")
    ap.add_argument("--steps-per-env", type=int, default=None, help="rollout length per iteration (default 32)")
    ap.add_argument("--seed", type=int, default=None, help="seed of the network, the sampler and the episodes (default: 0)")
    ap.add_argument("--device", default=None, help="Warp/torch device: cpu, cuda, cuda:0 (default: CUDA if available)")
    ap.add_argument("--run-dir", default=None, help="run directory (default: runs/<preset>_<sampler>_s<seed>_<time>)")
    ap.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its latest checkpoint")
    ap.add_argument("--overwrite", action="store_true", help="replace a vwarp run that already exists in --run-dir (only its own files: a folder holding anything else is refused; the old run is deleted once the new one has started)")
    ap.add_argument("--eval-every", type=int, default=None, help="evaluate on the evaluation terrain every N iterations (default: 10 on CUDA, 50 on CPU)")
    ap.add_argument("--eval-terrain", default=None, metavar="SPEC", help="terrain of the periodic evaluation: test (the paper's test terrain, level 4), test:<level>, val[:<level>] (the test recipe on another rock layout), train (the training levels at level 99; with --train-map the map itself) or train:<level> (default: test; train with --train-map)")
    ap.add_argument("--eval-trials", type=int, default=None, help="trials per evaluation (default: 50 on CUDA, 20 on CPU)")
    ap.add_argument("--warm-start-steps", type=int, default=None, help="before PPO, behaviour-clone the warm-start teacher from this many control steps of every env (0: off)")
    ap.add_argument("--warm-start-teacher", default=None, choices=list(WARM_START_TEACHERS), help="teacher of --warm-start-steps: stg (straight-to-goal, the default) or lookahead (the lookahead planner, which tries steering offsets in the simulator)")
    ap.add_argument("--easy-level", type=int, default=None, help="the training level of the final policy vs straight-to-goal comparison (default 30 of 0-99)")
    ap.add_argument("--easy-trials", type=int, default=None, help="trials of the final policy vs straight-to-goal comparison on the easy training level (default 50)")
    ap.add_argument("--encoder-precision", default=None, choices=("auto", "fp32", "bf16"), help="SWAE encoder inference precision (default auto: bf16 on CUDA and on CPUs with AVX512-BF16/AMX, 2.7x faster there with latents within 0.3 %% RMS of fp32; else fp32)")
    ap.add_argument("--no-nan-check", action="store_true", help="skip rsl-rl's per-step NaN check of observations (saves device syncs)")
    ap.add_argument("--goal-bonus", type=float, default=None, help="reward for reaching the goal (unscaled; default 3000 as the authors' code; 0: the paper's Table II)")
    ap.add_argument("--privileged-critic", action=argparse.BooleanOptionalAction, default=None, help="asymmetric actor-critic: the critic also sees goal distance, time left, roll, pitch and the level weight (the actor keeps the paper's observation)")
    ap.add_argument("--relief-obs", action=argparse.BooleanOptionalAction, default=None, help="beyond the paper: the policy also sees the patch's height range in m (the min-max normalised patch hides it)")
    ap.add_argument("--height-scan-obs", action=argparse.BooleanOptionalAction, default=None,
                    help="beyond the paper: the policy also sees an 8 x 8 height scan of the patch in m relative to the patch centre (vwarp.env.height_scan)")
    ap.add_argument("--action-repeat", type=int, default=None, metavar="K",
                    help="beyond the paper: the policy decides every K control steps (K x 0.1 s) and holds its action in between; "
                         "an env-step (--env-steps, metrics.csv) is then K control steps and PPO's gamma and lambda are per decision "
                         "(default 1: the paper's 10 Hz)")
    ap.add_argument("--stuck-end", type=float, default=None, metavar="SECONDS",
                    help="beyond the paper: end a training episode once the car has gained less than 0.5 m on its best distance to the goal for "
                         "this long, charged the discounted cost of staying stuck to the timeout (default 0: off; evaluation keeps the 20 s episodes)")
    ap.add_argument("--train-tiles", type=int, default=None, metavar="N",
                    help="beyond the paper: train on an N x N rock field of N^2 layouts of the testbed's recipe (same rock density; "
                         "the tiles' highest points average the map's), each episode's start and goal placed at a random point of it, instead of one map (default 1)")
    ap.add_argument("--select-on", default=None, metavar="TERRAIN",
                    help="beyond the paper: also evaluate on this terrain at every periodic evaluation (val: the test terrain's recipe on "
                         "another rock layout; or test[:L], train[:L]) and keep the best checkpoint there as checkpoints/model_best.pt")
    ap.add_argument("--select-trials", type=int, default=None, metavar="N",
                    help="trials of each --select-on evaluation (default: 4 x --eval-trials, i.e. 200 on CUDA, 80 on CPU: a maximum over "
                         "many noisy 50-trial scores mostly picks noise; on a GPU 200 trials take about as long as 50)")
    ap.add_argument("--vs-alpha", type=float, default=None, help="VertiSelector's staleness weight alpha of Eq. 3 (default 0.1)")
    ap.add_argument("--vs-beta", type=float, default=None, help="VertiSelector's rank exponent beta (default 0.1)")
    ap.add_argument("--vs-rank-form", default=None, choices=("temperature", "literal"), help="q_u proportional to rank^(-1/beta) (temperature, the authors' code and PLR; default) or rank^(-beta) as the paper prints it (literal)")
    ap.add_argument("--action-prior", default=None, choices=("none", "goal"), help="beyond the paper: goal = the actor is residual over straight-to-goal (steering 3 x heading error, full speed); none = the paper's actor")
    ap.add_argument("--learning-rate", type=float, default=None, help="PPO's (initial) learning rate (default 5e-4)")
    ap.add_argument("--lr-schedule", default=None, choices=("adaptive", "fixed"), help="adaptive (default): rsl-rl scales the rate towards --desired-kl; fixed: keep --learning-rate")
    ap.add_argument("--desired-kl", type=float, default=None, help="KL divergence the adaptive schedule aims at (default 0.01)")
    ap.add_argument("--num-mini-batches", type=int, default=None,
                    help="minibatches PPO cuts each rollout into (default 16 on the CPU, 4 on CUDA); with --num-learning-epochs it sets the "
                         "gradient steps per iteration")
    ap.add_argument("--num-learning-epochs", type=int, default=None, help="passes of PPO over each rollout (default 10 on the CPU, 5 on CUDA)")
    ap.add_argument("--init-std", type=float, default=None, help="initial std of the Gaussian actions (default 0.8)")
    ap.add_argument("--encoder", default=None, metavar="PATH", help="a SWAE encoder file of python -m vwarp.encoders.swae --out PATH for the policy's terrain latent (default: the preset's shipped one)")
    ap.add_argument("--train-map", default=None, metavar="PATH", help="beyond the paper: train on levels from flat ground to this elevation-map file (.npy, .png, .bmp, GeoTIFF; see vwarp.terrain.load_map) instead of the rock testbed")
    add_map_file_args(ap, "--train-map")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--distributed", action="store_true", help="data-parallel training under torchrun: one process per device, rank 0 writes the run")
    args = ap.parse_args(argv)
    # what the command line named (a resumed run keeps its settings: see RESUME_FIXED)
    on_off = {"privileged_critic", "relief_obs", "height_scan_obs"}  # --x / --no-x: False is a choice too
    args.given = {k for k, v in vars(args).items() if v is not None and (v is not False or k in on_off)}
    for k, v in (("sampler", "vs"), ("preset", "hmmwv"), ("seed", 0)):
        if getattr(args, k) is None:
            setattr(args, k, v)
    return args


#: Settings a resumed run keeps from its config.json (a flag of the same name must then give the run's value).
RESUME_FIXED = (
    "sampler", "preset", "num_envs", "steps_per_env", "seed", "warm_start_steps", "warm_start_teacher", "goal_bonus",
    "privileged_critic", "relief_obs", "height_scan_obs", "action_repeat", "stuck_end", "train_tiles", "select_on", "select_trials", "vs_alpha", "vs_beta", "vs_rank_form", "action_prior", "learning_rate", "lr_schedule",
    "desired_kl", "init_std", "encoder", "eval_terrain", "num_mini_batches", "num_learning_epochs",
)
#: Settings a resumed run may change (they do not change what is learnt).
RESUME_FREE = ("eval_every", "eval_trials", "easy_level", "easy_trials", "encoder_precision")


def resume_conflicts(args, settings) -> list[str]:
    """The flags given with ``--resume`` whose value differs from the resumed run's setting (as messages)."""
    out = []
    for name in RESUME_FIXED:
        if name in args.given and getattr(args, name) != getattr(settings, name):
            out.append(f"--{name.replace('_', '-')} {getattr(args, name)} (the run's: {getattr(settings, name)})")
    return out


def budget_minutes(args, on_gpu: bool) -> float | None:
    """The training wall-time budget (min) of a call: ``--max-minutes`` if given; else
    :data:`CPU_DEFAULT_MINUTES` for a new single-process CPU run that names no ``--iterations`` or
    ``--env-steps``; else None (no budget; a resumed run continues without one unless told)."""
    if args.max_minutes is not None:
        return args.max_minutes
    if on_gpu or args.resume or args.distributed or args.iterations is not None or args.env_steps is not None:
        return None
    return CPU_DEFAULT_MINUTES


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _check_new_run_files(args):
    """The files a new run names, checked before its run directory is prepared: ``--encoder`` against the preset,
    ``--train-map`` read and fitted to the task. Returns ``(MapFile record or None, error message or None)``."""
    if args.encoder is not None:
        from .encoders.swae import policy_encoder

        try:
            policy_encoder(args.preset, args.encoder)
        except (FileNotFoundError, ValueError) as e:
            return None, f"--encoder: {e}"
    if args.train_map is None:
        return None, None
    from .cli import map_file_options
    from .env.patch import coarse_map_warning
    from .env.task import task_config
    from .evaluate import check_task_fits
    from .terrain import MapFile

    try:
        record, m = MapFile.open(args.train_map, **map_file_options(args))
        check_task_fits(task_config(args.preset), m)
    except ValueError as e:  # EvaluateError is a ValueError
        return None, f"--train-map: {e}"
    warning = coarse_map_warning(m, args.preset)
    if warning:
        print(f"warning: --train-map: {warning}", file=sys.stderr)
    return record, None


# what a run writes into its directory (vwarp's files and rsl-rl's logger's): --overwrite replaces these and nothing else
RUN_DIR_ENTRIES = ("config.json", "checkpoints", "export", "git", "metrics.csv", "selection.csv", "summary.json", "summary_at_*.json",
                   "rsl_rl.log", "rsl_rl_rank*.log", "rank*.json", "events.out.tfevents.*")


def _is_run_config(path: Path) -> bool:
    """Whether ``path`` is a file holding a vwarp run's configuration (a JSON object with its ``settings`` and
    ``rsl_rl`` sections), not just any ``config.json``."""
    try:
        cfg = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(cfg, dict) and isinstance(cfg.get("settings"), dict) and isinstance(cfg.get("rsl_rl"), dict)


def _foreign_entries(run_dir: Path) -> list[str]:
    """The names in ``run_dir`` that no run writes (:data:`RUN_DIR_ENTRIES`), sorted."""
    from fnmatch import fnmatchcase

    return sorted(p.name for p in run_dir.iterdir() if not any(fnmatchcase(p.name, pat) for pat in RUN_DIR_ENTRIES))


def _prepare_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> str | None:
    """Check the run directory; returns an error message or None. Under ``overwrite`` an old run may be replaced
    (by :func:`_set_aside_old_run`) only if it is a vwarp run (its ``config.json`` is one) and the directory holds
    nothing else; nothing is deleted here."""
    from .cli import output_dir_error

    if resume and overwrite:
        return "--resume and --overwrite exclude each other"
    err = output_dir_error(run_dir, "--run-dir")
    if err:
        return err
    cfg = run_dir / "config.json"
    if resume:
        if not cfg.is_file():
            return f"--resume: {run_dir} holds no run (no config.json)"
        return None
    if run_dir.exists() and any(run_dir.iterdir()):
        is_run = _is_run_config(cfg)
        if not overwrite:
            if is_run and latest_checkpoint(run_dir) is None:
                return f"{run_dir} already holds a run that saved no checkpoint (stopped before its first iteration?); pass --overwrite to start it again"
            if is_run:
                return f"{run_dir} already holds a run; pass --resume to continue it or --overwrite to replace it"
            return f"{run_dir} already holds other files (not a vwarp run); choose another --run-dir"
        if not is_run:
            what = "a config.json that is not a vwarp run's" if cfg.exists() else "files that are not a vwarp run"
            return f"{run_dir} holds {what}; refusing to delete them (choose another --run-dir)"
        foreign = _foreign_entries(run_dir)
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            return f"{run_dir} holds a run and also files a run does not write ({shown}); refusing to delete them with it (move them away or choose another --run-dir)"
    return None


def _set_aside_old_run(run_dir: Path) -> Path | None:
    """Under ``--overwrite``, once :func:`_prepare_run_dir` has passed: move the old run out of ``run_dir`` into a hidden
    sibling folder (returned; deleted by :func:`_settle_old_run` once the new run has started, put back if it fails to),
    so that a new run that fails to start loses nothing. None when there is no old run. Where the folder cannot be
    renamed (no write access to its parent, or a symbolic link), the old run's files are deleted in place."""
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return None
    aside = run_dir.parent / f".{run_dir.name}.replaced-{os.getpid()}"
    try:
        if run_dir.is_symlink():  # a rename would move the link, not the folder it names
            raise OSError("a symbolic link")
        run_dir.rename(aside)
        return aside
    except OSError:
        for entry in run_dir.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        return None


def _settle_old_run(run_dir: Path, aside: Path, started: bool) -> None:
    """Delete the old run set aside (``started``: the new run got going), or put it back in ``run_dir`` in place of the
    new run's first files (it failed to start)."""
    if started:
        shutil.rmtree(aside, ignore_errors=True)
        return
    shutil.rmtree(run_dir, ignore_errors=True)
    try:
        aside.rename(run_dir)
    except OSError as e:  # (raised inside a finally: say where the old run is, do not hide the first error)
        print(f"note: the new run did not start, and the old run could not be put back ({e.strerror or e}): it is in {aside}", file=sys.stderr)
        return
    print(f"note: the new run did not start; the old run is back in {run_dir}", file=sys.stderr)


def _counted_world_size(run_dir: Path, settings: TrainSettings, default: int) -> int:
    """The process count whose envs a run's ``metrics.csv`` counts (its last row's env-steps per iteration over one
    process's), or ``default`` when there is no row to tell. Runs written before session 18 counted one process."""
    try:
        row = metrics_rows(run_dir)[-1]
        return max(1, round(int(row["env_steps"]) / (int(row["iteration"]) * replace(settings, world_size=1).env_steps_per_iteration())))
    except (OSError, IndexError, KeyError, ValueError, ZeroDivisionError):
        return default


def launch_token() -> str:
    """What the processes of one attempt of one torchrun launch share and no other attempt or launch does: torchrun's
    run id and restart count (an elastic restart is a new attempt), the rendezvous address and port, the host and the
    launching agent's pid (the workers' parent; one host only, as ``--distributed`` supports)."""
    import socket

    e = os.environ
    parts = (e.get("TORCHELASTIC_RUN_ID", ""), e.get("TORCHELASTIC_RESTART_COUNT", ""), e.get("MASTER_ADDR", ""), e.get("MASTER_PORT", ""))
    return ":".join(parts + (socket.gethostname(), str(os.getppid())))


def _config_ready(path: Path, token: str | None) -> bool:
    """Whether ``path`` holds a complete run configuration (of the launch ``token``, unless None)."""
    if not path.is_file():
        return False
    if token is None:
        return True
    try:
        return json.loads(path.read_text()).get("launch") == token
    except (OSError, ValueError):  # being written or replaced
        return False


def metrics_rows(run_dir) -> list[dict]:
    """The rows of ``run_dir/metrics.csv`` as dicts of strings (one per evaluation; column names in the module docstring)."""
    with (Path(run_dir) / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint with the highest iteration in ``run_dir/checkpoints``."""
    ck = [p for p in (run_dir / "checkpoints").glob("model_*.pt") if p.stem.split("_", 1)[1].isdigit()]  # not e.g. model_final.pt
    ck.sort(key=lambda p: int(p.stem.split("_", 1)[1]))
    return ck[-1] if ck else None


def build(settings: TrainSettings, run_dir: Path | None, patch_obs: bool = False):
    """Build the env (training terrain, sampler) and the runner.

    ``patch_obs`` adds the raw patch to the observations (and so to rsl-rl's rollout storage, 16 KiB per
    env-step); the paper's policy reads only the ``"policy"`` group, so training leaves it out.
    """
    import torch
    import warp as wp

    from .curriculum import make_sampler
    from .env.nav_env import TerrainNavEnv
    from .learn.runner import VwarpRunner

    dev = wp.get_device(settings.device)
    rank, world = _rank_world()
    torch.manual_seed(settings.seed)  # the same initial network on every rank
    terrain = settings.train_terrain(dev)
    kw = {}
    if settings.sampler == "vs":
        kw = dict(alpha=settings.vs_alpha, beta=settings.vs_beta, rank_form=settings.vs_rank_form)
    # each rank draws its own levels and episodes; the samplers' states are kept identical
    sampler = make_sampler(settings.sampler, terrain.num_levels, device=dev, seed=settings.seed + 7919 * rank, **kw)
    env = TerrainNavEnv(
        settings.num_envs, preset=settings.preset, terrain=terrain, sampler=sampler, seed=settings.seed + 104729 * rank, task=settings.task(),
        encoder=settings.policy_encoder(),
        reward_scale=settings.reward_scale, record_draws=world == 1, patch_obs=patch_obs, encoder_precision=settings.encoder_precision,
        validate_actions=settings.check_for_nan,  # both checks cost a device sync per step
        height_scan_obs=settings.height_scan_obs, action_repeat=settings.action_repeat,
    )
    cfg = rsl_rl_config(settings)
    log_dir = str(run_dir) if run_dir is not None else None
    meta = dict(config_id=settings.config_id(), preset=settings.preset, sampler=settings.sampler, swae_id=(getattr(env.encoder, "meta", {}) or {}).get("id"), seed=int(settings.seed))
    if settings.action_repeat != 1:  # a checkpoint evaluated without its run's config.json must still hold its actions
        meta["action_repeat"] = int(settings.action_repeat)
    runner = VwarpRunner(env, cfg, log_dir=log_dir, device=str(env.device), meta=meta)
    if world > 1:  # the networks are built alike; from here each rank explores with its own noise
        from .learn.distributed import rank_seed

        torch.manual_seed(rank_seed(settings.seed, rank))
    return env, runner


class Evaluator:
    """Periodic evaluation: ``trials`` episodes of the current policy on the test terrain's evaluation level
    (or ``level`` of the named set ``terrain_name``, or of the level set ``terrain``)."""

    def __init__(self, settings: TrainSettings, terrain_name: str = "test", level: int | None = None, trials: int | None = None, seed: int = 12345, terrain=None):
        from .env.nav_env import TerrainNavEnv
        from .terrain import NAMED_TERRAINS, named_terrain

        import warp as wp

        dev = wp.get_device(settings.device)
        if terrain is not None:  # e.g. the training env's own set: a map file is not read again
            self.terrain = terrain
        else:
            self.terrain = settings.train_terrain(dev) if terrain_name == "train" else named_terrain(terrain_name, settings.preset, device=dev)
        self.level = NAMED_TERRAINS[terrain_name].eval_level if level is None else level
        n = trials or settings.eval_trials
        self.env = TerrainNavEnv(n, preset=settings.preset, terrain=self.terrain, seed=seed, fixed_level=self.level, encoder=settings.policy_encoder(),
                                height_scan_obs=settings.height_scan_obs)
        self.seed = seed

    def __call__(self, act, method: str = "policy"):
        from .eval.trials import run_trials

        self.env.seed = self.seed
        self.env._counter.zero_()
        self.env.reset()
        return run_trials(self.env, act, method)


def straight_to_goal(obs, env):
    """The optimistic planner's rule: steer proportionally to the heading error, drive at full speed
    (the same rule as the actor's ``action_prior="goal"``)."""
    import torch

    from .learn.policy import GOAL_PRIOR_GAIN

    steer = (GOAL_PRIOR_GAIN * env.heading_error).clamp(-1.0, 1.0)
    return torch.stack([steer, torch.ones_like(steer)], dim=1)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.sampler not in SAMPLER_CHOICES:
        return _fail(f"unknown sampler {args.sampler!r}; choose one of {', '.join(SAMPLER_CHOICES)}")
    if args.preset not in PRESET_CHOICES:
        return _fail(f"unknown preset {args.preset!r}; choose one of {', '.join(PRESET_CHOICES)}")
    if args.max_minutes is not None and not (math.isfinite(args.max_minutes) and args.max_minutes > 0):
        return _fail(f"--max-minutes must be a positive number, got {args.max_minutes}")
    if args.distributed and args.max_minutes is not None:
        return _fail("--max-minutes cannot be combined with --distributed (every rank must run the same iterations)")
    if args.warm_start_steps is not None and args.warm_start_steps < 0:
        return _fail(f"--warm-start-steps must be 0 (off) or a positive integer, got {args.warm_start_steps}")
    vs_flags = [f"--{k.replace('_', '-')}" for k in ("vs_alpha", "vs_beta", "vs_rank_form") if getattr(args, k) is not None]
    if vs_flags and args.sampler != "vs" and not args.resume:
        return _fail(f"{', '.join(vs_flags)} set VertiSelector's parameters; --sampler {args.sampler} has none")
    if args.encoder is not None:
        args.encoder = str(Path(args.encoder).resolve())  # checked against the run's preset below
    map_flags = [f"--{k.replace('_', '-')}" for k in ("train_map", "extent", "z_range", "map_layout", "nodata_fill") if getattr(args, k) is not None]
    if map_flags and args.resume:
        return _fail(f"--resume continues a run on its own training terrain; {', '.join(map_flags)} cannot change it (start a new run)")
    if map_flags and args.train_map is None:
        return _fail(f"{', '.join(map_flags)} describe the map file of --train-map, which is not given")
    if args.iterations is not None and args.env_steps is not None:
        return _fail("give --iterations or --env-steps, not both")
    if args.warm_start_teacher is not None and not args.warm_start_steps:
        return _fail("--warm-start-teacher needs --warm-start-steps N (the control steps the teacher drives)")
    for flag in ("init_std", "learning_rate", "desired_kl"):
        v = getattr(args, flag)
        if v is not None and not (math.isfinite(v) and v > 0):
            return _fail(f"--{flag.replace('_', '-')} must be a positive number, got {v}")
    if args.vs_alpha is not None and not 0.0 <= args.vs_alpha <= 1.0:
        return _fail(f"--vs-alpha must lie in [0, 1], got {args.vs_alpha}")
    if args.vs_beta is not None and not (math.isfinite(args.vs_beta) and args.vs_beta >= 0.0):
        return _fail(f"--vs-beta must be a non-negative number, got {args.vs_beta}")
    if args.action_prior == "none":
        args.action_prior = None
    if args.goal_bonus is not None and _goal_bonus_error(args.goal_bonus, "--goal-bonus"):
        return _fail(_goal_bonus_error(args.goal_bonus, "--goal-bonus"))
    if args.stuck_end is not None:
        from .env.task import stuck_end_error, task_config
        from .vehicle import vehicle_preset

        err = stuck_end_error(args.stuck_end, vehicle_preset(args.preset).control_dt, task_config(args.preset).episode_time)
        if err:
            return _fail(f"--stuck-end: {err}")
    if args.action_repeat is not None and args.action_repeat < 1:
        return _fail(f"--action-repeat must be a positive integer (control steps per decision), got {args.action_repeat}")
    if args.action_repeat is not None and args.action_repeat > 1 and args.warm_start_steps:
        return _fail("--warm-start-steps clones a teacher that decides every control step; it cannot be combined with --action-repeat > 1")
    if args.train_tiles is not None and args.train_tiles < 1:
        return _fail(f"--train-tiles must be a positive integer, got {args.train_tiles}")
    if args.train_tiles is not None and args.train_tiles > 1 and args.train_map is not None:
        return _fail("--train-tiles tiles the rock testbed; it cannot be combined with --train-map (one map file)")
    for flag, spec in (("--eval-terrain", args.eval_terrain), ("--select-on", args.select_on)):
        if spec is not None:
            try:
                parse_eval_terrain(spec)
            except ValueError as e:
                return _fail(f"{flag}: {e}")
    if args.select_trials is not None and args.select_on is None and not args.resume:
        return _fail("--select-trials sets the trials of the --select-on evaluations; name the terrain with --select-on (e.g. --select-on val)")
    if args.easy_level is not None:
        from .terrain import NAMED_TERRAINS

        n = NAMED_TERRAINS["train"].num_levels
        if not 0 <= args.easy_level < n:
            return _fail(f"--easy-level must be a training level in [0, {n - 1}], got {args.easy_level}")
    for name in ("num_envs", "iterations", "env_steps", "steps_per_env", "eval_every", "eval_trials", "select_trials", "easy_trials", "num_mini_batches", "num_learning_epochs"):
        v = getattr(args, name)
        if v is not None and v < 1:
            return _fail(f"--{name.replace('_', '-')} must be a positive integer, got {v}")

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    wp.init()
    rank, world = _rank_world()
    if args.distributed and world < 2:
        return _fail("--distributed needs several processes: start it with torchrun --nproc_per_node K -m vwarp.train --distributed ...")
    if world > 1 and not args.distributed:
        return _fail(f"started as one of {world} processes: pass --distributed")
    if args.distributed and not args.run_dir:
        return _fail("--distributed needs an explicit --run-dir (shared by all ranks)")
    device = args.device or default_device()
    if device == "cuda":
        device = "cuda:0"
    if args.distributed and device.startswith("cuda"):
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
    try:
        wp.get_device(device)
    except Exception:
        return _fail(f"unknown or unavailable device {device!r} (Warp sees: {', '.join(str(d) for d in wp.get_devices())})")
    on_gpu = device.startswith("cuda")
    rollout = (args.num_envs or 128) * (args.steps_per_env or 32)  # (the default envs are far more than enough)
    default_mini_batches, default_epochs = default_ppo_update(device)
    mini_batches = args.num_mini_batches or default_mini_batches
    epochs = args.num_learning_epochs or default_epochs
    if not args.resume and rollout < mini_batches:
        return _fail(f"a rollout of --num-envs {args.num_envs} x --steps-per-env {args.steps_per_env or 32} = {rollout} env-steps cannot be cut into "
                     f"PPO's {mini_batches} minibatches; use at least {mini_batches} env-steps per iteration (or fewer --num-mini-batches)")

    map_record = None
    if not args.resume:  # before the run directory is prepared (--overwrite empties it): a bad file is a message, nothing is lost
        map_record, err = _check_new_run_files(args)
        if err:
            return _fail(err)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.run_dir or f"runs/{args.preset}_{args.sampler}_s{args.seed}_{stamp}")
    if rank == 0:
        err = _prepare_run_dir(run_dir, args.resume, args.overwrite)
        if err:
            return _fail(err)
    elif args.resume and not (run_dir / "config.json").is_file():
        return _fail(f"--resume: {run_dir} holds no run (no config.json)")
    else:
        # let rank 0 check (and possibly clear) the directory and write its config first: a new run's config names
        # this launch (an old run's config.json, about to be replaced under --overwrite, does not)
        deadline = time.time() + 300
        while not _config_ready(run_dir / "config.json", None if args.resume else launch_token()):
            if time.time() > deadline:
                return _fail(f"rank {rank}: rank 0 did not set up {run_dir} within 300 s (see rank 0's output)")
            time.sleep(0.2)

    from .encoders.swae import resolve_precision

    if args.resume:
        try:
            saved = json.loads((run_dir / "config.json").read_text())
            # runs from before the goal-bonus / privileged-critic / relief settings trained without them: keep it so
            settings = TrainSettings(**{**LEGACY_SETTINGS, **saved["settings"]})
        except (ValueError, TypeError, KeyError) as e:  # JSONDecodeError is a ValueError; unknown or missing keys
            return _fail(f"--resume: {run_dir / 'config.json'} is not a readable vwarp run configuration ({type(e).__name__}: {e})")
        if settings.select_on and settings.select_trials is None:  # a run from before the setting selected on eval_trials' count
            settings.select_trials = settings.eval_trials
        conflicts = resume_conflicts(args, settings)
        if settings.world_size is None:  # a run from before it was recorded: what its metrics counted
            settings.world_size = _counted_world_size(run_dir, settings, world)
        if settings.world_size != world:
            conflicts.append(f"{world} process(es) (the run's: {settings.world_size}; its env-steps count every process's envs)")
        if conflicts:
            return _fail(f"--resume continues {run_dir} with its own settings; these flags differ from them: {'; '.join(conflicts)} (start a new run to change them)")
        settings.device = device
        for name in RESUME_FREE:
            if name in args.given:
                v = getattr(args, name)
                setattr(settings, name, resolve_precision(v, device) if name == "encoder_precision" else v)
        if args.no_nan_check:
            settings.check_for_nan = False
        if args.iterations:
            settings.iterations = args.iterations
    else:
        eval_trials = args.eval_trials or (50 if on_gpu else 20)
        settings = TrainSettings(
            sampler=args.sampler,
            preset=args.preset,
            num_envs=args.num_envs or (16384 if on_gpu else 128),
            iterations=args.iterations or (300 if on_gpu else 150),
            steps_per_env=args.steps_per_env or 32,
            seed=args.seed,
            device=device,
            eval_every=args.eval_every or (10 if on_gpu else 50),
            eval_trials=eval_trials,
            select_trials=(args.select_trials or 4 * eval_trials) if args.select_on else None,
            encoder_precision=resolve_precision(args.encoder_precision or "auto", device),  # the config records what "auto" chose
            check_for_nan=not args.no_nan_check,
            # flags left out keep the TrainSettings defaults
            eval_terrain=args.eval_terrain or ("train" if map_record is not None else "test"),
            num_mini_batches=mini_batches,
            num_learning_epochs=epochs,
            world_size=world,
            **{k: getattr(args, k) for k in ("encoder", "easy_level", "easy_trials", "warm_start_steps", "warm_start_teacher", "goal_bonus", "privileged_critic", "relief_obs", "height_scan_obs", "action_repeat", "stuck_end", "train_tiles", "select_on", "action_prior", "init_std", "learning_rate", "lr_schedule", "desired_kl", "vs_alpha", "vs_beta", "vs_rank_form") if getattr(args, k) is not None},
        )
    if map_record is not None:
        settings.train_map = map_record.to_dict()
    elif settings.train_map is not None:  # a resumed run on a map file: the same file, unchanged
        from .terrain import MapFile

        try:
            MapFile.from_dict(settings.train_map).load()
        except ValueError as e:
            return _fail(f"the run's training map: {e}")
    if args.env_steps:  # env-steps of all ranks, as the metrics count them
        settings.iterations = max(1, math.ceil(args.env_steps / settings.env_steps_per_iteration()))
    settings.max_minutes = budget_minutes(args, on_gpu)
    if args.resume and settings.encoder is not None:  # a new run's was checked above; a resumed run's file may be gone
        from .encoders.swae import policy_encoder

        try:
            policy_encoder(settings.preset, settings.encoder)
        except (FileNotFoundError, ValueError) as e:
            return _fail(f"--encoder: {e}" if "encoder" in args.given else f"the run's encoder: {e}")

    aside = _set_aside_old_run(run_dir) if rank == 0 and args.overwrite else None
    started = False
    try:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            return _fail(f"cannot create --run-dir {run_dir}: {e.strerror or e}")
        if rank == 0 and not args.resume:
            from .vehicle import vehicle_preset

            config = {"settings": settings.__dict__, "rsl_rl": rsl_rl_config(settings), "task": settings.task().to_dict(), "vehicle": vehicle_preset(settings.preset).to_dict()}
            if world > 1:
                config["launch"] = launch_token()
            (run_dir / "config.json").write_text(json.dumps(config, indent=2, default=str))
        log_name = "rsl_rl.log" if rank == 0 else f"rsl_rl_rank{rank}.log"
        with (run_dir / log_name).open("a") as log, contextlib.redirect_stdout(log):
            env, runner = build(settings, run_dir if rank == 0 else None)
        started = True
    finally:
        if aside is not None:
            _settle_old_run(run_dir, aside, started)
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    start_iter = 0
    if args.resume:
        ck = latest_checkpoint(run_dir)
        if ck is None:
            return _fail(f"--resume: no checkpoint in {run_dir / 'checkpoints'} (the run stopped before its first iteration?); pass --overwrite instead to start it again")
        from .learn.checkpoint import CheckpointError

        try:
            runner.load(str(ck))
        except CheckpointError as e:
            return _fail(str(e))
        start_iter = runner.next_iteration
        print(f"resuming {run_dir} from {ck.name} (iteration {start_iter})")
        summary = run_dir / "summary.json"
        if rank == 0 and summary.is_file():
            # the summary describes the run as it ended before; kept under the iteration count it describes, so that a
            # resumed run stopped before its own summary is not taken for a finished one at the old count
            summary.replace(run_dir / f"summary_at_{start_iter}.json")

    if settings.warm_start_steps > 0 and not args.resume:
        from .learn.warmstart import clone_teacher

        teacher = straight_to_goal
        if settings.warm_start_teacher == "lookahead":
            from .planners import make_planner

            teacher = make_planner("lookahead")
        ws = clone_teacher(runner, env, teacher, steps=settings.warm_start_steps, std=settings.warm_start_std, seed=settings.seed)
        if rank == 0:
            print(f"warm start: cloned {WARM_START_TEACHERS[settings.warm_start_teacher]} from {ws['samples']} samples (MSE {ws['loss_first']:.3f} -> {ws['loss_last']:.4f})", file=sys.stderr)
    if rank != 0:
        return worker_loop(settings, env, runner, run_dir, start_iter, rank)
    try:
        return train_loop(settings, env, runner, run_dir, start_iter, quiet=args.quiet)
    except KeyboardInterrupt:
        return save_on_interrupt(runner, run_dir, start_iter + settings.iterations)
    finally:
        runner.close_log_writer()


def save_on_interrupt(runner, run_dir: Path, end_iter: int) -> int:
    """Ctrl-C during training: checkpoint the state at the end of the last completed iteration (not the
    half-updated one the interrupt left) and say how ``--resume`` trains the rest (``end_iter``: the
    iteration the run was to stop before); exit code 130."""
    it, verb = runner.last_completed_iteration, "saved"
    if it is not None:  # named after the state it holds (rsl-rl counts an iteration before its callbacks ran)
        path = run_dir / "checkpoints" / f"model_{it}.pt"
        runner.save_last_completed(str(path))
    elif runner.current_learning_iteration is not None:  # resumed, and interrupted before an iteration completed
        path, verb = latest_checkpoint(run_dir), "its checkpoint is still"
        it = int(path.stem.split("_")[1]) if path is not None else None
    if it is None:
        print(f"\ninterrupted before the first iteration finished: nothing to resume; start again with --run-dir {run_dir} --overwrite", file=sys.stderr)
        return 130
    left = end_iter - (it + 1)
    if left > 0:
        print(f"\ninterrupted after iteration {it}: {verb} {path}\ntrain the {left} iterations left with: python -m vwarp.train --run-dir {run_dir} --resume --iterations {left}", file=sys.stderr)
    else:
        print(f"\ninterrupted after training (iteration {it}, {verb} {path}) but before the final evaluation and summary: "
              f"evaluate it with python -m vwarp.evaluate --policy {run_dir}", file=sys.stderr)
    return 130


def write_rank_digest(env, runner, run_dir: Path, rank: int) -> None:
    """``rank<r>.json``: a hash of the policy and critic parameters and the sampler's q (to compare ranks)."""
    from .learn.distributed import state_digest

    q = _q(env)
    import torch

    rng = hashlib.sha256(torch.get_rng_state().numpy().tobytes()).hexdigest()[:16]  # the ranks' exploration streams must differ
    d = dict(rank=rank, actor=state_digest(runner.alg.actor), critic=state_digest(runner.alg.critic), q=[float(x) for x in q] if q is not None else None,
             iteration=runner.next_iteration, torch_rng=rng)
    (run_dir / f"rank{rank}.json").write_text(json.dumps(d))


def worker_loop(settings: TrainSettings, env, runner, run_dir: Path, start_iter: int, rank: int) -> int:
    """A non-zero rank: the same learning chunks as rank 0, no evaluation and no files but its digest."""
    it, end_iter = start_iter, start_iter + settings.iterations
    log = (run_dir / f"rsl_rl_rank{rank}.log").open("a")
    while it < end_iter:
        chunk = min(settings.eval_every, end_iter - it)
        runner.next_iteration = it
        with contextlib.redirect_stdout(log):
            runner.learn(num_learning_iterations=chunk)  # leaves next_iteration at it + chunk
        it += chunk
    log.close()
    write_rank_digest(env, runner, run_dir, rank)
    return 0


def _q(env):
    s = env.sampler
    return s.probabilities().float().cpu().numpy() if s is not None else None


def learn_within_budget(learn, chunk: int, per_iter_s: float | None, time_left=None, clock=time.time) -> tuple[int, float]:
    """Run ``learn(n)`` for ``chunk`` iterations in all; returns ``(iterations done, seconds per iteration of
    the last call)``.

    Without a budget (``time_left`` None, or no ``per_iter_s`` measured yet) one call does the chunk. With one,
    ``time_left()`` gives the seconds still available: the chunk is cut to what fits, and when that might not
    fit after all (its estimate above 75 % of what is left) it is learnt in pieces of at most
    :data:`BUDGET_PIECE` iterations, each sized by the last piece's time per iteration; it stops when not one
    more iteration fits (0 done: the budget was spent before the chunk).
    """
    done = 0
    while done < chunk:
        piece = chunk - done
        if time_left is not None and per_iter_s is not None:
            left = time_left()
            fit = int(left // per_iter_s)
            if fit < 1:
                break
            piece = min(piece, fit)
            if piece * per_iter_s > 0.75 * left:
                piece = min(piece, BUDGET_PIECE)
        t = clock()
        learn(piece)
        done += piece
        per_iter_s = (clock() - t) / piece
    return done, per_iter_s


SELECTION_FIELDS = ["iteration", "env_steps", "select_successes", "select_trials", "test_successes", "test_trials", "best_iteration"]


def best_selection(run_dir: Path) -> dict | None:
    """The row of ``run_dir/selection.csv`` whose checkpoint ``checkpoints/model_best.pt`` holds (the one the last row's
    ``best_iteration`` names: the most selection-terrain successes, the earliest of equals, since the choice last started),
    as ``{iteration, env_steps, successes, trials, test_successes, test_trials}``. None without rows, and None where
    ``model_best.pt`` is missing (a run copied without it): the choice then starts afresh, so that the next evaluation
    writes the file again instead of the summary naming one that is not there; the rows before stay in the file, and the
    new rows' ``best_iteration`` names the new choice."""
    path = run_dir / "selection.csv"
    if not path.is_file() or not (run_dir / "checkpoints" / "model_best.pt").is_file():
        return None
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    chosen = int(rows[-1]["best_iteration"])
    for r in reversed(rows):
        if int(r["iteration"]) == chosen:
            return dict(iteration=chosen, env_steps=int(r["env_steps"]), successes=int(r["select_successes"]), trials=int(r["select_trials"]),
                        test_successes=int(r["test_successes"]), test_trials=int(r["test_trials"]))
    return None  # a best_iteration without its row (an edited file): start afresh rather than guess


class CheckpointSelector:
    """``settings.select_on``: evaluate each periodic policy on the selection terrain too, append ``selection.csv`` and keep
    the best one as ``checkpoints/model_best.pt`` (a strictly higher success rate replaces it; an earlier call's best counts,
    see :func:`best_selection`)."""

    def __init__(self, settings: TrainSettings, env, run_dir: Path):
        import torch

        name, level = parse_eval_terrain(settings.select_on)
        self._rng_devices = [env.device.index or 0] if env.device.type == "cuda" else []  # torch.random.fork_rng's
        with torch.random.fork_rng(devices=self._rng_devices):  # building its encoder draws from torch's generator: training stays the same run
            self.evaluator = Evaluator(settings, terrain_name=name, level=level, trials=settings.select_trials, terrain=env.terrain if name == "train" else None)
        self.label = f"{settings.train_terrain_name() if name == 'train' else name}:{self.evaluator.level}"
        self.run_dir = run_dir
        self.path = run_dir / "selection.csv"
        self.best = best_selection(run_dir)

    def __call__(self, runner, act, iteration: int, env_steps: int, test_res) -> None:
        import torch

        with torch.random.fork_rng(devices=self._rng_devices):
            res = self.evaluator(act)
        final = self.run_dir / "checkpoints" / "model_best.pt"
        staged = None
        if self.best is None or res.successes * self.best["trials"] > self.best["successes"] * res.trials:  # a higher success rate
            staged = final.with_name("model_best.pt.partial")  # in place once its row is written: file and record agree
            runner.save(str(staged))
            self.best = dict(iteration=iteration, env_steps=env_steps, successes=res.successes, trials=res.trials, test_successes=test_res.successes, test_trials=test_res.trials)
        self._append(iteration, env_steps, res, test_res)
        if staged is not None:
            os.replace(staged, final)

    def _append(self, iteration: int, env_steps: int, res, test_res) -> None:
        new = not self.path.exists()
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=SELECTION_FIELDS)
            if new:
                w.writeheader()
            w.writerow(dict(iteration=iteration, env_steps=env_steps, select_successes=res.successes, select_trials=res.trials,
                            test_successes=test_res.successes, test_trials=test_res.trials, best_iteration=self.best["iteration"]))

    def summary(self) -> dict | None:
        """The ``summary.json`` entry: the terrain and the best row (None before any evaluation)."""
        if self.best is None:
            return None
        return dict(terrain=self.label, checkpoint=str(self.run_dir / "checkpoints" / "model_best.pt"), **self.best)


def train_loop(settings: TrainSettings, env, runner, run_dir: Path, start_iter: int, quiet: bool = False) -> int:
    """Train ``settings.iterations`` iterations in chunks of ``eval_every``, evaluating after each chunk.

    ``settings.max_minutes``: wall-time budget of this call (min). Each chunk after the first is shortened to the
    iterations that still fit, by the time per iteration and per evaluation measured last, and training
    stops when not one more iteration fits; a chunk in which the budget may bind is learnt in short pieces
    (:func:`learn_within_budget`; a machine that slowed down mid-chunk overran a 12-minute budget by 75 s
    before), so the overrun is at most the misestimate of one piece and one evaluation.
    """
    import torch
    from tqdm import tqdm

    from .eval.trials import TABLE_HEADER, describe_paired, paired_comparison, policy_actor

    eval_name, eval_level = parse_eval_terrain(settings.eval_terrain)
    # the training levels are the env's own (a map file is not read again)
    evaluator = Evaluator(settings, terrain_name=eval_name, level=eval_level, terrain=env.terrain if eval_name == "train" else None)
    eval_label = settings.train_terrain_name() if eval_name == "train" else eval_name
    selector = CheckpointSelector(settings, env, run_dir) if settings.select_on else None
    metrics_path = run_dir / "metrics.csv"
    L = env.terrain.num_levels
    new_file = not metrics_path.exists()
    fields_ = ["iteration", "env_steps", "wall_time_s", "train_success_rate", "test_successes", "test_trials"] + [f"q_{i:03d}" for i in range(L)]
    steps_per_iter = settings.env_steps_per_iteration()
    end_iter = start_iter + settings.iterations
    t0 = time.time()
    prior_wall = 0.0
    if not new_file:
        rows = metrics_rows(run_dir)
        if rows:
            prior_wall = float(rows[-1]["wall_time_s"])
    log_file = (run_dir / "rsl_rl.log").open("a")
    bar = tqdm(total=settings.iterations, desc=f"train {settings.preset}/{settings.sampler}", unit="it", disable=quiet, file=sys.stderr, dynamic_ncols=True)
    it = start_iter
    last = None
    max_minutes = settings.max_minutes
    budget_s = 60.0 * max_minutes if max_minutes is not None else None
    per_iter_s = eval_s = None

    def learn(n):
        with contextlib.redirect_stdout(log_file):
            runner.learn(num_learning_iterations=n)  # leaves runner.next_iteration n further

    def time_left():
        return budget_s - (time.time() - t0) - eval_s

    with metrics_path.open("a", newline="") as mf:
        writer = csv.DictWriter(mf, fieldnames=fields_)
        if new_file:
            writer.writeheader()
        while it < end_iter:
            runner.next_iteration = it
            chunk, per_iter_s = learn_within_budget(learn, min(settings.eval_every, end_iter - it), per_iter_s, time_left if budget_s is not None else None)
            if chunk == 0:
                print(f"stopping after {it - start_iter} iterations: the {max_minutes:g} min budget is spent (--max-minutes; --iterations trains a fixed count)", file=sys.stderr)
                break
            it += chunk
            te = time.time()
            policy = runner.get_inference_policy(device=str(env.device))
            act = policy_actor(policy, settings.action_repeat)
            res = evaluator(act)
            if selector is not None:
                selector(runner, act, it, it * steps_per_iter, res)
            eval_s = time.time() - te
            runner.alg.train_mode()
            q = _q(env)
            row = dict(
                iteration=it,
                env_steps=it * steps_per_iter,
                wall_time_s=round(prior_wall + time.time() - t0, 2),
                train_success_rate=round(float(env._ema["success_rate"]), 4),
                test_successes=res.successes,
                test_trials=res.trials,
            )
            for i in range(L):
                row[f"q_{i:03d}"] = f"{q[i]:.5f}" if q is not None else ""
            writer.writerow(row)
            mf.flush()
            bar.update(chunk)
            bar.set_postfix(eval=f"{res.successes}/{res.trials}", train=f"{row['train_success_rate']:.2f}")
            last = res
    bar.close()
    # next_iteration is it: the checkpoint's "iter" is it - 1, its last completed iteration
    runner.save(str(run_dir / "checkpoints" / f"model_{it - 1}.pt"))
    if getattr(runner, "is_distributed", False):
        write_rank_digest(env, runner, run_dir, 0)
    runner.close_log_writer()  # the scalars of the last chunk reach the event file before the final evaluation
    log_file.close()

    # final evaluation: the test terrain and an easy training level, policy vs straight-to-goal
    policy = runner.get_inference_policy(device=str(env.device))
    # 50 trials by default (the paper's count): with 20, a 55 % and a 60 % controller are indistinguishable
    easy = Evaluator(settings, terrain_name="train", level=settings.easy_level, trials=settings.easy_trials, terrain=env.terrain)
    res_easy = easy(policy_actor(policy, settings.action_repeat), "policy")
    res_easy_op = easy(straight_to_goal, "straight-to-goal")
    res_test_op = evaluator(straight_to_goal, "straight-to-goal")
    paired = paired_comparison(res_easy, res_easy_op)  # the same trials: which ones only one of them reached
    summary = {
        "iterations": it,
        "env_steps": it * steps_per_iter,
        "wall_time_s": round(prior_wall + time.time() - t0, 1),
        "device_name": device_name(settings.device),
        "test": {"terrain": eval_label, "level": evaluator.level, "policy": last.to_dict() if last else None, "straight_to_goal": res_test_op.to_dict()},
        "easy": {"terrain": settings.train_terrain_name(), "level": settings.easy_level, "policy": res_easy.to_dict(), "straight_to_goal": res_easy_op.to_dict(), "paired": paired},
    }
    if selector is not None:
        summary["best"] = selector.summary()
    from .learn.export import export_policy

    try:
        summary["export"] = export_policy(runner, env.encoder, run_dir / "export", env.params.max_speed, env.params.max_steer, env.patch_size, relief=settings.relief_obs, height_scan=settings.height_scan_obs,
                                           decision_period=env.dt * env.action_repeat)
    except Exception as e:  # export is a convenience: report, never lose the trained run over it
        summary["export"] = {"error": f"{type(e).__name__}: {e}"}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print()
    print(f"Evaluation terrain {eval_label}, level {evaluator.level} ({last.trials if last else 0} trials):")
    print(TABLE_HEADER)
    if last:
        print(last.row())
    print(res_test_op.row())
    on_map = "" if settings.train_map is None else f" of {settings.train_map['path']}"
    print(f"Easy training level {settings.easy_level}{on_map} ({res_easy.trials} trials):")
    print(res_easy.row())
    print(res_easy_op.row())
    verdict = "beats" if res_easy.successes > res_easy_op.successes else ("ties with" if res_easy.successes == res_easy_op.successes else "does not beat")
    print(
        f"the policy {verdict} straight-to-goal on the easy level ({res_easy.successes} vs {res_easy_op.successes} of {res_easy.trials}; "
        f"{describe_paired(paired, 'the policy', 'straight-to-goal')})"
    )
    if selector is not None and selector.best is not None:
        b = selector.best
        print(f"best checkpoint on {selector.label}: {b['successes']}/{b['trials']} at iteration {b['iteration']} ({b['env_steps']:,} env-steps; "
              f"the evaluation terrain then: {b['test_successes']}/{b['test_trials']}): {run_dir / 'checkpoints' / 'model_best.pt'}")
    print()
    print(f"run directory : {run_dir}")
    print(f"  config      : {run_dir / 'config.json'}")
    print(f"  metrics     : {run_dir / 'metrics.csv'}")
    print(f"  checkpoints : {run_dir / 'checkpoints'}")
    print(f"  tensorboard : tensorboard --logdir {run_dir}")
    print(f"  summary     : {run_dir / 'summary.json'}")
    print(f"  deployment  : {run_dir / 'export'} (TorchScript policy.pt, ONNX policy.onnx, policy.json)")
    print(f"view it with  : python -m vwarp.view --run {run_dir}")
    return 0


def shutdown_process_group() -> None:
    """Release torch.distributed's process group (a ``--distributed`` run) before the interpreter exits: left to the
    interpreter's teardown, gloo's threads can abort a rank at exit ("terminate called without an active exception")."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    try:
        rc = main()
    finally:
        shutdown_process_group()
    sys.exit(rc)
