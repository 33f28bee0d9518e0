"""Level samplers (curricula) behind one interface: VertiSelector, uniform (VR), manual stages (MC).

>>> sampler = make_sampler("vs", num_levels=100, device="cpu", seed=0)
>>> levels = sampler.sample(4096)                  # (4096,) int64 torch tensor on the device
>>> sampler.resample_(levels, mask=dones)          # in place where an env is reset
>>> sampler.update(episode_levels, episode_scores, successes)

See :mod:`vwarp.curriculum.base` for the interface conventions.
"""

from .base import LevelSampler
from .factory import SAMPLERS, make_sampler
from .manual import DEFAULT_THRESHOLDS, ManualCurriculum
from .uniform import UniformSampler
from .vertiselector import RANK_FORMS, UNSEEN_SCHEDULES, VertiSelector

__all__ = [
    "LevelSampler",
    "VertiSelector",
    "UniformSampler",
    "ManualCurriculum",
    "make_sampler",
    "SAMPLERS",
    "RANK_FORMS",
    "UNSEEN_SCHEDULES",
    "DEFAULT_THRESHOLDS",
]
