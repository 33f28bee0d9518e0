"""The navigation task of the paper (Sec. III-C, IV-A): start/goal sampling, reward, termination.

Everything per step runs in the Warp kernels below, one thread per env. Configuration lives in two
dataclasses: :class:`TaskConfig` (geometry and episode length, per vehicle preset) and
:class:`RewardConfig` (the paper's Table II weights and the original code's variants).

Reward (paper Sec. IV-A, Table II; defaults)::

    r = w1 * dd - w2 * [dd < stuck_distance]                       progress, stuck
        - w3 * sum_{roll, pitch} max(0, |angle| - alpha)            rollover (angles in rad)
        - (w4 * d_remain + c) * [t >= T]                            timeout
        + goal_bonus * [success]                                    (0 in the paper; 3000 in the code)

``dd`` is the decrease of the distance to the goal over the 0.1 s step (m). The original code's
rollover form, ``-w3 * (|angle| / alpha) * (|angle| - alpha)``, is ``rollover="original"``.

Termination: ``success`` (within ``success_radius`` of the goal), ``timeout`` (``t >= T``), ``flipped``
(the chassis' up axis tilted more than ``flip_tilt``, 75 deg, from vertical: on its side or over),
``out_of_map`` (the CG left the map's extent). The original code has no flip or out-of-map
termination: a flipped vehicle sits, stuck and tilted, until the timeout, paying the stuck and rollover
penalties every step and the timeout penalty at the end. Ending such an episode early without a cost
would make flipping the *cheapest* way to fail (PPO then learns to drive flat out). ``early_end`` sets
what the step that flips or leaves the map is charged: ``"timeout"`` (default) the timeout penalty
``w4 * d_remain + c``, as if the episode had timed out there; ``"rest_of_episode"`` what the original
would still charge, ``remaining steps * (w2 + rollover penalty at the current angles) + w4 * d_remain + c``
(thousands: it swamps the progress reward and made PPO's action noise grow in a CPU trial); ``"none"``
nothing (plus the optional constants ``flip_penalty``/``out_of_map_penalty`` in every mode).
Beyond the paper, ``stuck_end_time`` > 0 (s; 0, the default, is off) also ends an episode as ``stuck`` once the
car has not come ``stuck_end_progress`` (m) closer to the goal than its best distance so far for that long: a stuck car
otherwise sits out the rest of the 20 s, and those steps teach nothing. The step that ends it is charged what the
paper's episode would still cost a car that stays where it is, discounted as PPO discounts it
(``stuck_end_discount``, gamma per control step; a run with ``--action-repeat K`` gives gamma^(1/K)):
``w2 * sum_{k=1..R} gamma^k + gamma^R * (w4 * d_remain + c)`` for the ``R`` control steps left, so the return of a car that stays stuck is the paper's. For training only (evaluation keeps the paper's
timeout).
The paper's timeout penalty is applied at the last step and the episode ends there
as in the original code (a terminal outcome, not a truncation): with ``timeout_is_terminal=True``
(default) ``extras["time_outs"]`` reports no time-outs, so PPO does not bootstrap over the penalty;
with ``False`` the time-outs are reported and rsl-rl bootstraps the value of the last state.

Geometry: ``"hmmwv"`` follows the original — start on a circle of radius 10.5 m around the map centre at
a random angle, facing the centre; goal on the circle on the far side at least 20 m away (angular
offset pi +- 35.5 deg), success within 4 m. ``"v4w"`` scales this to the 3.1 x 1.3 m course: start at
one end (x = -1.2 m, y uniform in +-0.3 m, heading +x +- 15 deg), goal at the other end (x = +1.2 m,
y uniform in +-0.3 m), success within 0.25 m (about the car's width plus a wheel: the 4 m of the original
are 19 % of its 21 m course; 0.25 m is 10 % of 2.4 m, tighter, since the course is narrow). Because the
v4w course is ~9x shorter than the hmmwv's, its distance-based weights (w1, w4) are scaled by 8 and its
stuck threshold by the ratio of top speeds (0.25), so both presets see rewards of the same size; its stuck ending's
progress threshold is 0.5 m / 8.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import warp as wp

from ..vehicle.kernels import quat_to_rpy


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights (paper Table II). Distances in m, angles in rad, times in s."""

    progress_weight: float = 50.0  # w1, per m of progress
    stuck_penalty: float = 10.0  # w2
    stuck_distance: float = 0.01  # m of progress per control step (0.1 s by default) below which the stuck penalty applies
    rollover_weight: float = 20.0  # w3
    rollover_threshold: float = math.radians(30.0)  # alpha
    rollover: str = "paper"  # "paper" or "original"
    timeout_distance_weight: float = 10.0  # w4, per m remaining
    timeout_penalty: float = 100.0  # c
    goal_bonus: float = 0.0  # 3000 in the original code
    flip_penalty: float = 0.0
    out_of_map_penalty: float = 0.0
    early_end: str = "timeout"
    stuck_end_time: float = 0.0  # s without stuck_end_progress of new progress that end an episode as stuck; 0: off
    stuck_end_progress: float = 0.5  # m closer to the goal than the best distance so far that count as progress
    stuck_end_discount: float = 0.99  # gamma per control step with which the rest of a stuck episode is charged

    def __post_init__(self):
        if self.rollover not in ("paper", "original"):
            raise ValueError(f"rollover must be 'paper' or 'original', got {self.rollover!r}")
        if self.early_end not in ("timeout", "rest_of_episode", "none"):
            raise ValueError(f"early_end must be 'timeout', 'rest_of_episode' or 'none', got {self.early_end!r}")
        if not (math.isfinite(self.stuck_end_time) and self.stuck_end_time >= 0):
            raise ValueError(f"stuck_end_time must be a non-negative number of seconds (0: off), got {self.stuck_end_time}")
        if not (math.isfinite(self.stuck_end_progress) and self.stuck_end_progress > 0):
            raise ValueError(f"stuck_end_progress must be a positive distance in m, got {self.stuck_end_progress}")
        if not (0 < self.stuck_end_discount <= 1):
            raise ValueError(f"stuck_end_discount must lie in (0, 1], got {self.stuck_end_discount}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TaskConfig:
    """Episode geometry and limits of one preset.

    Attributes:
        preset: vehicle/terrain preset name.
        layout: ``"circle"`` (start and goal on a circle around the centre) or ``"course"`` (start at
            x = -course_half_length, goal at +course_half_length).
        circle_radius: radius of the start/goal circle, m (layout circle).
        min_goal_distance: minimum start-goal distance, m (layout circle).
        course_half_length: |x| of start and goal, m (layout course).
        course_half_width: start and goal y are uniform in +-this, m (layout course).
        start_heading_noise: the start heading deviates from the nominal by up to this, rad.
        success_radius: success when the CG is within this distance of the goal (2-D), m.
        episode_time: T, s.
        drop_height: start height above the resting pose, m.
        flip_tilt: the episode ends as ``flipped`` once the chassis' up axis tilts more than this from
            vertical (rad; 75 deg: on its side or over).
        centre_spread_x, centre_spread_y: beyond the paper, each episode's layout (circle or course) is shifted by a
            uniform random offset in +-these from the map centre, m (0: centred, the paper's; training on a tiled rock
            field, ``vwarp.train --train-tiles``, spreads it over the field).
        reward: the :class:`RewardConfig`.
    """

    preset: str
    layout: str
    circle_radius: float = 10.5
    min_goal_distance: float = 20.0
    course_half_length: float = 1.2
    course_half_width: float = 0.3
    start_heading_noise: float = 0.0
    success_radius: float = 4.0
    episode_time: float = 20.0
    drop_height: float = 0.0
    flip_tilt: float = math.radians(75.0)
    centre_spread_x: float = 0.0
    centre_spread_y: float = 0.0
    reward: RewardConfig = RewardConfig()

    def replace(self, **kw) -> "TaskConfig":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        d = asdict(self)
        return d


TASKS: dict[str, TaskConfig] = {
    "hmmwv": TaskConfig(preset="hmmwv", layout="circle", success_radius=4.0, drop_height=0.05),
    "v4w": TaskConfig(
        preset="v4w",
        layout="course",
        course_half_length=1.2,
        course_half_width=0.3,
        start_heading_noise=math.radians(15.0),
        success_radius=0.25,
        drop_height=0.005,
        reward=RewardConfig(progress_weight=400.0, stuck_distance=0.0025, timeout_distance_weight=80.0, stuck_end_progress=0.0625),
    ),
}


def task_config(preset: str, **overrides) -> TaskConfig:
    """The :class:`TaskConfig` of ``preset`` (``"v4w"`` or ``"hmmwv"``) with optional overrides."""
    if preset not in TASKS:
        raise ValueError(f"unknown task preset {preset!r}; choose one of {sorted(TASKS)}")
    return TASKS[preset].replace(**overrides) if overrides else TASKS[preset]


@wp.struct
class TaskConst:
    """Task constants as kernels see them."""

    layout: int  # 0 circle, 1 course
    circle_radius: float
    goal_spread: float  # half-width of the goal's angular offset around pi, rad
    course_half_length: float
    course_half_width: float
    start_heading_noise: float
    centre_spread_x: float
    centre_spread_y: float
    success_radius: float
    max_steps: int
    half_x: float
    half_y: float
    max_speed: float
    max_steer: float
    flip_cos: float
    w_progress: float
    w_stuck: float
    stuck_distance: float
    w_rollover: float
    rollover_threshold: float
    rollover_original: int
    w_timeout_distance: float
    timeout_penalty: float
    goal_bonus: float
    flip_penalty: float
    out_of_map_penalty: float
    early_end_mode: int  # cost of a flip / leaving the map: 0 none, 1 the timeout penalty, 2 the rest of the episode
    stuck_end_steps: int  # control steps without new progress that end an episode as stuck (0: off)
    stuck_end_progress: float
    stuck_end_discount: float


def stuck_end_error(seconds: float, control_dt: float, episode_time: float) -> str | None:
    """Why ``seconds`` is not a usable stuck-ending time (None when it is, 0 = off): negative or not finite, shorter
    than one control step (``control_dt``, s), or not shorter than the episode (``episode_time``, s: it could never fire)."""
    if not (math.isfinite(seconds) and seconds >= 0):
        return f"the stuck ending's time must be a non-negative number of seconds (0: off), got {seconds}"
    if seconds > 0 and round(seconds / control_dt) < 1:
        return f"the stuck ending's time {seconds} s is shorter than one control step ({control_dt} s)"
    if seconds >= episode_time:
        return f"the stuck ending's time {seconds} s is not shorter than the {episode_time} s episode: it could never end one"
    return None


def task_const(cfg: TaskConfig, max_speed: float, max_steer: float, control_dt: float, size_x: float, size_y: float) -> TaskConst:
    """Fill :class:`TaskConst` from the configs (host side)."""
    tc = TaskConst()
    tc.layout = 0 if cfg.layout == "circle" else 1
    if cfg.layout not in ("circle", "course"):
        raise ValueError(f"layout must be 'circle' or 'course', got {cfg.layout!r}")
    tc.circle_radius = cfg.circle_radius
    if cfg.layout == "circle":
        ratio = cfg.min_goal_distance / (2.0 * cfg.circle_radius)
        if ratio > 1.0:
            raise ValueError(f"min_goal_distance {cfg.min_goal_distance} m exceeds the circle's diameter {2 * cfg.circle_radius} m")
        tc.goal_spread = math.pi - 2.0 * math.asin(ratio)
    else:
        tc.goal_spread = 0.0
    tc.course_half_length = cfg.course_half_length
    tc.course_half_width = cfg.course_half_width
    # every start and goal must lie on the map (else each episode ends after one step as "out of map")
    if not (cfg.centre_spread_x >= 0 and cfg.centre_spread_y >= 0 and math.isfinite(cfg.centre_spread_x) and math.isfinite(cfg.centre_spread_y)):
        raise ValueError(f"centre_spread_x/y must be non-negative distances in m, got {cfg.centre_spread_x}, {cfg.centre_spread_y}")
    if cfg.layout == "circle":
        reach_x = reach_y = cfg.circle_radius
    else:
        reach_x, reach_y = cfg.course_half_length, cfg.course_half_width
    reach_x, reach_y = reach_x + cfg.centre_spread_x, reach_y + cfg.centre_spread_y
    if reach_x >= 0.5 * size_x or reach_y >= 0.5 * size_y:
        raise ValueError(
            f"the starts and goals of the {cfg.layout!r} layout reach +-{reach_x:g} m in x and +-{reach_y:g} m in y, beyond "
            f"the {size_x:g} x {size_y:g} m map: use a larger map or a smaller "
            + ("circle_radius" if cfg.layout == "circle" else "course_half_length / course_half_width")
            + (" or centre spread" if cfg.centre_spread_x or cfg.centre_spread_y else "")
        )
    tc.start_heading_noise = cfg.start_heading_noise
    tc.centre_spread_x = cfg.centre_spread_x
    tc.centre_spread_y = cfg.centre_spread_y
    tc.success_radius = cfg.success_radius
    tc.max_steps = int(round(cfg.episode_time / control_dt))
    tc.half_x = 0.5 * size_x
    tc.half_y = 0.5 * size_y
    tc.max_speed = max_speed
    tc.max_steer = max_steer
    tc.flip_cos = math.cos(cfg.flip_tilt)
    r = cfg.reward
    tc.w_progress = r.progress_weight
    tc.w_stuck = r.stuck_penalty
    tc.stuck_distance = r.stuck_distance
    tc.w_rollover = r.rollover_weight
    tc.rollover_threshold = r.rollover_threshold
    tc.rollover_original = 1 if r.rollover == "original" else 0
    tc.w_timeout_distance = r.timeout_distance_weight
    tc.timeout_penalty = r.timeout_penalty
    tc.goal_bonus = r.goal_bonus
    tc.flip_penalty = r.flip_penalty
    tc.out_of_map_penalty = r.out_of_map_penalty
    tc.early_end_mode = {"none": 0, "timeout": 1, "rest_of_episode": 2}[r.early_end]
    err = stuck_end_error(r.stuck_end_time, control_dt, cfg.episode_time)
    if err:
        raise ValueError(f"stuck_end_time: {err}")
    tc.stuck_end_steps = int(round(r.stuck_end_time / control_dt))
    tc.stuck_end_progress = r.stuck_end_progress
    tc.stuck_end_discount = r.stuck_end_discount
    return tc


@wp.func
def wrap_angle(a: float):
    """Angle wrapped to [-pi, pi)."""
    return a - 2.0 * wp.pi * wp.floor((a + wp.pi) / (2.0 * wp.pi))


@wp.func
def rollover_penalty(tc: TaskConst, angle: float):
    """Penalty of one tilt angle (rad) beyond the threshold, paper or original form."""
    excess = wp.max(wp.abs(angle) - tc.rollover_threshold, 0.0)
    if tc.rollover_original == 1:
        return tc.w_rollover * (wp.abs(angle) / tc.rollover_threshold) * excess
    return tc.w_rollover * excess


@wp.func
def rest_of_episode_penalty(tc: TaskConst, d: float, rpy: wp.vec3, remaining_steps: int):
    """What the original's episode would still cost a vehicle that flipped (or left the map) now: it has
    no such termination, so the vehicle would sit there, stuck and tilted, until the timeout.

    ``remaining_steps * (w2 + rollover penalty at the current roll and pitch) + w4 * d + c``.
    """
    per_step = tc.w_stuck + rollover_penalty(tc, rpy[0]) + rollover_penalty(tc, rpy[1])
    return float(wp.max(remaining_steps, 0)) * per_step + tc.w_timeout_distance * d + tc.timeout_penalty


@wp.func
def stuck_rest_penalty(tc: TaskConst, d: float, remaining_steps: int):
    """What the paper's episode would still cost, discounted by ``stuck_end_discount`` (gamma), a car that stays
    stuck where it is for the ``remaining_steps`` steps to the timeout: ``w2 * sum_{k=1..R} gamma^k + gamma^R *
    (w4 * d + c)`` (the rollover penalty of its tilt left out)."""
    r = float(wp.max(remaining_steps, 0))
    g = tc.stuck_end_discount
    steps_sum = r
    if g < 1.0:
        steps_sum = g * (1.0 - wp.pow(g, r)) / (1.0 - g)
    return tc.w_stuck * steps_sum + wp.pow(g, r) * (tc.w_timeout_distance * d + tc.timeout_penalty)


@wp.kernel(enable_backward=False)
def sample_episode_kernel(
    tc: TaskConst,
    seed: int,
    counter: wp.array(dtype=wp.int32),
    mask: wp.array(dtype=wp.bool),
    poses: wp.array(dtype=wp.vec3),
    goals: wp.array(dtype=wp.vec2),
):
    """For every env with ``mask[e]``: a new start pose ``(x, y, yaw)`` and goal ``(x, y)`` (m, rad), the layout shifted by
    a random offset in +-``centre_spread_x/y`` where those are set."""
    e = wp.tid()
    if not mask[e]:
        return
    st = wp.rand_init(seed, counter[0] * 1000003 + e)
    if tc.layout == 0:
        a = wp.randf(st, -wp.pi, wp.pi)
        r = tc.circle_radius
        sx = r * wp.cos(a)
        sy = r * wp.sin(a)
        yaw = a + wp.pi + wp.randf(st, -tc.start_heading_noise, tc.start_heading_noise)
        g = a + wp.pi + wp.randf(st, -tc.goal_spread, tc.goal_spread)
        poses[e] = wp.vec3(sx, sy, wrap_angle(yaw))
        goals[e] = wp.vec2(r * wp.cos(g), r * wp.sin(g))
    else:
        sy = wp.randf(st, -tc.course_half_width, tc.course_half_width)
        gy = wp.randf(st, -tc.course_half_width, tc.course_half_width)
        yaw = wp.randf(st, -tc.start_heading_noise, tc.start_heading_noise)
        poses[e] = wp.vec3(-tc.course_half_length, sy, yaw)
        goals[e] = wp.vec2(tc.course_half_length, gy)
    if tc.centre_spread_x > 0.0 or tc.centre_spread_y > 0.0:  # drawn after the rest: centred episodes keep their draws
        ox = wp.randf(st, -tc.centre_spread_x, tc.centre_spread_x)
        oy = wp.randf(st, -tc.centre_spread_y, tc.centre_spread_y)
        pz = poses[e]
        gz = goals[e]
        poses[e] = wp.vec3(pz[0] + ox, pz[1] + oy, pz[2])
        goals[e] = wp.vec2(gz[0] + ox, gz[1] + oy)


@wp.kernel(enable_backward=False)
def advance_counter_kernel(counter: wp.array(dtype=wp.int32)):
    counter[0] = counter[0] + 1


@wp.kernel(enable_backward=False)
def observe_scalars_kernel(
    tc: TaskConst,
    pos: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.quat),
    vel: wp.array(dtype=wp.vec3),
    goals: wp.array(dtype=wp.vec2),
    heading_error: wp.array(dtype=float),
    speed: wp.array(dtype=float),
    rpy_out: wp.array(dtype=wp.vec3),
    dist_out: wp.array(dtype=float),
):
    """Heading error to the goal / pi in [-1, 1], forward speed / max_speed clipped to [-1, 1], rpy, goal distance."""
    e = wp.tid()
    p = pos[e]
    q = rot[e]
    rpy = quat_to_rpy(q)
    g = goals[e]
    dx = g[0] - p[0]
    dy = g[1] - p[1]
    err = wrap_angle(wp.atan2(dy, dx) - rpy[2])
    heading_error[e] = err / wp.pi
    v_fwd = wp.dot(vel[e], wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0)))
    speed[e] = wp.clamp(v_fwd / tc.max_speed, -1.0, 1.0)
    rpy_out[e] = rpy
    dist_out[e] = wp.sqrt(dx * dx + dy * dy)


@wp.kernel(enable_backward=False)
def reward_kernel(
    tc: TaskConst,
    pos: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.quat),
    goals: wp.array(dtype=wp.vec2),
    prev_dist: wp.array(dtype=float),
    steps: wp.array(dtype=wp.int64),
    reward: wp.array(dtype=float),
    done: wp.array(dtype=wp.bool),
    success: wp.array(dtype=wp.bool),
    timeout: wp.array(dtype=wp.bool),
    flipped: wp.array(dtype=wp.bool),
    out_of_map: wp.array(dtype=wp.bool),
    dist_out: wp.array(dtype=float),
    best_dist: wp.array(dtype=float),
    best_step: wp.array(dtype=wp.int64),
    stuck: wp.array(dtype=wp.bool),
):
    """Reward and termination of the step that just ran; ``steps[e]`` already counts it. ``best_dist`` / ``best_step``
    (in and out): the best distance to the goal so far (m) and the step it was reached (for the stuck ending)."""
    e = wp.tid()
    p = pos[e]
    q = rot[e]
    g = goals[e]
    dx = g[0] - p[0]
    dy = g[1] - p[1]
    d = wp.sqrt(dx * dx + dy * dy)
    dd = prev_dist[e] - d
    rpy = quat_to_rpy(q)
    r = tc.w_progress * dd
    if dd < tc.stuck_distance:
        r = r - tc.w_stuck
    r = r - rollover_penalty(tc, rpy[0]) - rollover_penalty(tc, rpy[1])
    up_z = wp.quat_rotate(q, wp.vec3(0.0, 0.0, 1.0))[2]
    is_success = d <= tc.success_radius
    is_flipped = up_z < tc.flip_cos
    is_out = wp.abs(p[0]) > tc.half_x or wp.abs(p[1]) > tc.half_y
    is_timeout = steps[e] >= wp.int64(tc.max_steps) and not is_success
    if is_success:
        r = r + tc.goal_bonus
    if is_timeout:
        r = r - (tc.w_timeout_distance * d + tc.timeout_penalty)
    if is_flipped and not is_success:
        r = r - tc.flip_penalty
    if is_out and not is_success:
        r = r - tc.out_of_map_penalty
    if (is_flipped or is_out) and not is_success and not is_timeout:
        if tc.early_end_mode == 1:
            r = r - (tc.w_timeout_distance * d + tc.timeout_penalty)
        elif tc.early_end_mode == 2:
            r = r - rest_of_episode_penalty(tc, d, rpy, tc.max_steps - wp.int32(steps[e]))
    is_stuck = False
    if tc.stuck_end_steps > 0:
        if d < best_dist[e] - tc.stuck_end_progress:
            best_dist[e] = d
            best_step[e] = steps[e]
        is_stuck = steps[e] - best_step[e] >= wp.int64(tc.stuck_end_steps) and not (is_success or is_timeout or is_flipped or is_out)
        if is_stuck:
            r = r - stuck_rest_penalty(tc, d, tc.max_steps - wp.int32(steps[e]))
    reward[e] = r
    success[e] = is_success
    timeout[e] = is_timeout
    flipped[e] = is_flipped and not is_success
    out_of_map[e] = is_out and not is_success
    stuck[e] = is_stuck
    done[e] = is_success or is_timeout or is_flipped or is_out or is_stuck
    dist_out[e] = d
