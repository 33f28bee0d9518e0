"""Named terrain sets of the paper: 100 training levels and a more uneven test terrain."""

from __future__ import annotations

from dataclasses import dataclass

from .elevation_map import ElevationMap
from .generate import ROCK_PRESETS, flat_like, rock_testbed
from .terrain_set import TerrainSet


@dataclass(frozen=True)
class NamedTerrain:
    """Recipe of a named terrain set.

    Attributes:
        seed: seed of the rugged base map I_N.
        amplitude: factor on the preset's ``max_height``; a float, or a dict preset -> factor.
        rock_factor: factor on the preset's number of rocks (the test terrain is a denser, more uneven
            rock field than the training terrain).
        num_levels: number of interpolated levels.
        eval_level: the level used for evaluation trials (the original evaluates a single test level,
            a = 0.44, i.e. level 4 of 10 with a = i / 9).
    """

    seed: int
    amplitude: float | dict
    rock_factor: float
    num_levels: int
    eval_level: int


NAMED_TERRAINS: dict[str, NamedTerrain] = {
    "train": NamedTerrain(seed=0, amplitude=1.0, rock_factor=1.0, num_levels=100, eval_level=99),
    # Test amplitudes calibrated so that the straight-to-goal planner (OP) succeeds in about 14 of the 50
    # evaluation trials, the paper's OP figure (Table I), at level 4, start/goal seed 12345. Session 4 set hmmwv 0.8
    # (then 12/50; 1.0 -> 1/50, 0.75 -> 19/50) and v4w 1.6 (13/50; 1.5 -> 17/50, 1.25 -> 24/50). The physics of sessions
    # 15-18 (tyre sidewalls, 33 chassis rays that let a car high-centre) moved hmmwv's OP to 6/50 at 0.8; session 22
    # recalibrated it on OP alone: 0.6 -> 36, 0.65 -> 31, 0.7 -> 24, 0.75 -> 14/50 (NP 16, WMVCT 19 there; the
    # paper: 13, 20). v4w at 1.6 still gives 15/50.
    "test": NamedTerrain(seed=1001, amplitude={"hmmwv": 0.75, "v4w": 1.6}, rock_factor=1.3, num_levels=10, eval_level=4),
    # beyond the paper: a validation terrain, the test terrain's recipe on another rock layout, for choosing a checkpoint
    # during training (python -m vwarp.train --select-on val) without looking at the test terrain; its hmmwv amplitude
    # calibrated as the test terrain's (OP: 0.6 -> 32, 0.65 -> 29, 0.7 -> 13, 0.75 -> 7, 0.8 -> 6 of 50)
    "val": NamedTerrain(seed=2002, amplitude={"hmmwv": 0.7, "v4w": 1.6}, rock_factor=1.3, num_levels=10, eval_level=4),
}


def amplitude_of(spec: NamedTerrain, preset: str) -> float:
    """The height factor of ``spec`` for ``preset`` (1.0 where a per-preset table does not name it)."""
    a = spec.amplitude
    return float(a.get(preset, 1.0)) if isinstance(a, dict) else float(a)


def named_terrain(name: str = "train", preset: str = "v4w", device=None, requires_grad: bool = False, tiles: int = 1, **rock_overrides) -> TerrainSet:
    """The named terrain set ``name`` (``"train"`` or ``"test"``) at the scale of ``preset`` on ``device``.

    ``tiles`` > 1: the rugged map is a rock field of ``tiles x tiles`` layouts of the same recipe
    (:func:`vwarp.terrain.generate.rock_testbed`'s ``tiles``; 1: the paper's single map). Extra keyword arguments override
    :func:`vwarp.terrain.generate.rock_testbed` parameters (e.g. a coarser ``nx``/``ny`` for quick tests, or ``seed``:
    the set's recipe on another rock layout).
    """
    rugged = named_rugged_map(name, preset, tiles, **rock_overrides)
    return TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=NAMED_TERRAINS[name].num_levels, device=device, requires_grad=requires_grad)


def named_rugged_map(name: str = "train", preset: str = "v4w", tiles: int = 1, **rock_overrides) -> ElevationMap:
    """The rugged map (heights in m) of the named set ``name``: its top level ``I_N``; arguments as :func:`named_terrain`'s."""
    if name not in NAMED_TERRAINS:
        raise ValueError(f"unknown terrain set {name!r}; choose one of {sorted(NAMED_TERRAINS)}")
    if preset not in ROCK_PRESETS:
        raise ValueError(f"unknown terrain preset {preset!r}; choose one of {sorted(ROCK_PRESETS)}")
    spec = NAMED_TERRAINS[name]
    base = ROCK_PRESETS[preset]
    kw = dict(max_height=base.max_height * amplitude_of(spec, preset), num_rocks=int(round(base.num_rocks * spec.rock_factor)))
    kw.update(seed=spec.seed)
    kw.update(rock_overrides)
    return rock_testbed(preset, tiles=tiles, **kw)


def map_terrain(rugged: ElevationMap, num_levels: int = NAMED_TERRAINS["train"].num_levels, device=None) -> TerrainSet:
    """The level set of Eq. 1 from a given map (e.g. one read from a file): flat ground ``I_0`` to the map as
    ``I_N``, in ``num_levels`` levels (default: as many as the training set).

    The map is first shifted so that its lowest point lies at z = 0 m: a survey's heights above sea level
    (hundreds of metres) would cost float32 positions their sub-millimetre resolution, and the shift
    changes no physics. Level ``i`` is then ``(i / N) * (map - min(map))``.
    """
    h = rugged.heights
    base = ElevationMap(h - h.min(), rugged.size_x, rugged.size_y) if h.min() != 0.0 else rugged
    return TerrainSet.from_maps(flat_like(base), base, num_levels=num_levels, device=device)


def training_terrain(preset: str, device=None, train_map: dict | None = None, tiles: int = 1) -> TerrainSet:
    """A training run's levels: the named ``"train"`` set of ``preset`` (a ``tiles x tiles`` rock field for ``tiles`` > 1,
    ``python -m vwarp.train --train-tiles``) or, with ``train_map`` (a :class:`vwarp.terrain.MapFile` record, ``--train-map``),
    the levels of that file (:func:`recorded_map_terrain`). ``ValueError`` for both at once, or a map file gone or changed."""
    if train_map is None:
        return named_terrain("train", preset, device=device, tiles=tiles)
    if tiles > 1:
        raise ValueError("train_tiles tiles the rock testbed; a training map file is one map")
    return recorded_map_terrain(train_map, device=device)


def training_terrain_name(train_map: dict | None = None, tiles: int = 1) -> str:
    """How records name :func:`training_terrain`'s levels: ``"train"``, ``"train (N x N tiles)"`` or the map file's path."""
    if train_map is not None:
        return train_map["path"]
    return "train" if tiles == 1 else f"train ({tiles} x {tiles} tiles)"


def recorded_map_terrain(record: dict, device=None) -> TerrainSet:
    """The training levels of a run on a map file (``python -m vwarp.train --train-map``): :func:`map_terrain` of the
    file its :class:`vwarp.terrain.MapFile` ``record`` (``to_dict()``) names, read as recorded; ``ValueError`` if the
    record is malformed or the file gone or changed."""
    from .io import MapFile

    return map_terrain(MapFile.from_dict(record).load(), device=device)
