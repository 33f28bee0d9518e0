"""Build a level sampler by name (the ``curriculum`` entry of a training config)."""

from __future__ import annotations

from .base import LevelSampler
from .manual import ManualCurriculum
from .uniform import UniformSampler
from .vertiselector import VertiSelector

__all__ = ["make_sampler", "SAMPLERS"]

#: Canonical names -> classes. Aliases: the paper's method names "vertiselector", "vr", "mc".
SAMPLERS: dict[str, type[LevelSampler]] = {"vs": VertiSelector, "uniform": UniformSampler, "manual": ManualCurriculum}
_ALIASES = {"vertiselector": "vs", "vr": "uniform", "mc": "manual"}


def make_sampler(name: str, num_levels: int, device=None, **kw) -> LevelSampler:
    """Create the sampler called ``name``.

    Args:
        name: ``"vs"`` (:class:`VertiSelector`), ``"uniform"`` (:class:`UniformSampler`, paper's
            VR) or ``"manual"`` (:class:`ManualCurriculum`, paper's MC); case-insensitive; the
            aliases ``"vertiselector"``, ``"vr"``, ``"mc"`` are accepted too.
        num_levels: number of levels.
        device: Warp device.
        **kw: passed to the class (e.g. ``alpha``, ``beta``, ``seed``, ``thresholds``).

    Raises:
        ValueError: for an unknown name, naming the valid ones.
    """
    key = str(name).lower()
    key = _ALIASES.get(key, key)
    if key not in SAMPLERS:
        valid = ", ".join(repr(n) for n in [*SAMPLERS, *_ALIASES])
        raise ValueError(f"unknown sampler {name!r}; valid options: {valid}")
    return SAMPLERS[key](num_levels, device=device, **kw)
