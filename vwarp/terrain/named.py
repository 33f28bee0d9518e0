"""Named terrain sets of the paper: 100 training levels and a more uneven test terrain."""

from __future__ import annotations

from dataclasses import dataclass

from .generate import ROCK_PRESETS, flat_like, rock_testbed
from .terrain_set import TerrainSet


@dataclass(frozen=True)
class NamedTerrain:
    """Recipe of a named terrain set.

    Attributes:
        seed: seed of the rugged base map I_N.
        amplitude: factor on the preset's ``max_height`` (the test terrain is more uneven).
        rock_factor: factor on the preset's number of rocks.
        num_levels: number of interpolated levels.
        eval_level: the level used for evaluation trials (the original evaluates a single test level,
            a = 0.44, i.e. level 4 of 10 with a = i / 9).
    """

    seed: int
    amplitude: float
    rock_factor: float
    num_levels: int
    eval_level: int


NAMED_TERRAINS: dict[str, NamedTerrain] = {
    "train": NamedTerrain(seed=0, amplitude=1.0, rock_factor=1.0, num_levels=100, eval_level=99),
    "test": NamedTerrain(seed=1001, amplitude=1.25, rock_factor=1.3, num_levels=10, eval_level=4),
}


def named_terrain(name: str = "train", preset: str = "v4w", device=None, requires_grad: bool = False, **rock_overrides) -> TerrainSet:
    """The named terrain set ``name`` (``"train"`` or ``"test"``) at the scale of ``preset`` on ``device``.

    Extra keyword arguments override :func:`vwarp.terrain.generate.rock_testbed` parameters (e.g. a
    coarser ``nx``/``ny`` for quick tests).
    """
    if name not in NAMED_TERRAINS:
        raise ValueError(f"unknown terrain set {name!r}; choose one of {sorted(NAMED_TERRAINS)}")
    if preset not in ROCK_PRESETS:
        raise ValueError(f"unknown terrain preset {preset!r}; choose one of {sorted(ROCK_PRESETS)}")
    spec = NAMED_TERRAINS[name]
    base = ROCK_PRESETS[preset]
    kw = dict(max_height=base.max_height * spec.amplitude, num_rocks=int(round(base.num_rocks * spec.rock_factor)))
    kw.update(rock_overrides)
    rugged = rock_testbed(preset, seed=spec.seed, **kw)
    return TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=spec.num_levels, device=device, requires_grad=requires_grad)
