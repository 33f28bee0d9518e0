"""Baseline planners of the paper (OP, NP, WMVCT) and an MPPI planner on the full batched simulator.

Every planner is a :class:`~vwarp.planners.base.Planner`: ``planner(obs, env) -> actions (N, 2)`` drives
all envs of a :class:`~vwarp.env.nav_env.TerrainNavEnv` at once (torch, on ``env.device``), so it plugs
into :func:`vwarp.eval.trials.run_trials` directly. Build one by name with :func:`make_planner`.

=========  ==========================================================================================
``op``     :class:`OptimisticPlanner` -- P control on the goal heading error, full speed (flat-world).
``np``     :class:`NaivePlanner` -- the original's 5-column patch rule.
``wmvct``  :class:`WMVCTPlanner` -- sampling over a bicycle model + learned roll/pitch on the footprint.
``mppi``   :class:`MPPIPlanner` -- MPPI with rollouts in the 6-DoF simulator itself (beyond the paper).
``lookahead``  :class:`LookaheadPlanner` -- OP plus the best of a few steering offsets, each tried in the
           simulator for a few seconds (beyond the paper).
=========  ==========================================================================================
"""

from __future__ import annotations

import inspect
import numbers

from .base import Planner
from .lookahead import LookaheadPlanner
from .mppi import MPPIPlanner
from .naive import NaivePlanner
from .optimistic import OptimisticPlanner
from .wmvct import WMVCTPlanner

#: Planner names -> classes.
PLANNERS: dict[str, type[Planner]] = {"op": OptimisticPlanner, "np": NaivePlanner, "wmvct": WMVCTPlanner, "mppi": MPPIPlanner, "lookahead": LookaheadPlanner}


def planner_key(name: str) -> str:
    """The registry key of planner ``name`` (case-insensitive). Raises ``ValueError`` for an unknown name."""
    key = str(name).lower()
    if key not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(PLANNERS)}")
    return key


def planner_options(name: str) -> dict:
    """Constructor options of planner ``name`` and their defaults."""
    cls = PLANNERS[name]
    sig = inspect.signature(cls.__init__)
    return {k: p.default for k, p in sig.parameters.items() if k != "self" and p.kind == p.POSITIONAL_OR_KEYWORD}


def make_planner(name: str, **options) -> Planner:
    """The planner called ``name`` (``op``, ``np``, ``wmvct``, ``mppi``, ``lookahead``) with constructor ``options``.

    Raises:
        ValueError: unknown name or option (the message lists the valid ones).
    """
    key = planner_key(name)
    valid = planner_options(key)
    bad = sorted(set(options) - set(valid))
    if bad:
        raise ValueError(f"unknown option(s) {', '.join(bad)} for planner {key!r}; valid: {', '.join(valid) or '(none)'}")
    for k, v in options.items():
        err = _option_type_error(valid[k], v)
        if err:
            raise ValueError(f"option {k} of planner {key!r} must be {err}, got {v!r}")
    return PLANNERS[key](**options)


def _option_type_error(default, value) -> str | None:
    """What kind of value an option with ``default`` takes, if ``value`` is not one (None: it is, or anything goes)."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, numbers.Real):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return "a number"
        if isinstance(default, numbers.Integral) and not isinstance(value, numbers.Integral) and not float(value).is_integer():
            return "an integer"
        return None
    if isinstance(default, str):
        return None if isinstance(value, str) else "text"
    return None


__all__ = ["LookaheadPlanner", "MPPIPlanner", "NaivePlanner", "OptimisticPlanner", "PLANNERS", "Planner", "WMVCTPlanner", "make_planner", "planner_key", "planner_options"]
