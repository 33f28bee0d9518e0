"""Evaluation: N trials of any policy or planner on a terrain level, and the paper's Table I metrics."""

from .rollouts import RolloutRecorder, load_rollouts
from .trials import TABLE_HEADER, TrialResult, describe_paired, metrics_from_trajectories, paired_comparison, policy_actor, run_trials

__all__ = ["TABLE_HEADER", "RolloutRecorder", "TrialResult", "describe_paired", "load_rollouts", "metrics_from_trajectories", "paired_comparison", "policy_actor", "run_trials"]
