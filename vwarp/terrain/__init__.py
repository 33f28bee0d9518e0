"""Terrain: elevation maps (numpy), interpolated level sets on a Warp device, and device functions.

See :mod:`vwarp.terrain.elevation_map` for the coordinate convention shared by all of vwarp.
"""

from .device import TerrainData, terrain_friction, terrain_height, terrain_height_grad, terrain_normal
from .elevation_map import ElevationMap
from .generate import ROCK_PRESETS, RockTestbedParams, flat, flat_like, plane, rock_testbed
from .io import MapFile, load_map, save_map
from .named import NAMED_TERRAINS, map_terrain, named_rugged_map, named_terrain, recorded_map_terrain, training_terrain, training_terrain_name
from .terrain_set import DEFAULT_FRICTION, DEFAULT_RESTITUTION, TerrainSet
from . import reference

__all__ = [
    "DEFAULT_FRICTION",
    "DEFAULT_RESTITUTION",
    "ElevationMap",
    "MapFile",
    "NAMED_TERRAINS",
    "ROCK_PRESETS",
    "RockTestbedParams",
    "TerrainData",
    "TerrainSet",
    "flat",
    "flat_like",
    "load_map",
    "map_terrain",
    "recorded_map_terrain",
    "named_rugged_map",
    "named_terrain",
    "plane",
    "reference",
    "rock_testbed",
    "save_map",
    "terrain_friction",
    "terrain_height",
    "terrain_height_grad",
    "terrain_normal",
]
