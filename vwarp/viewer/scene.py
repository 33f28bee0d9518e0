"""Scene building blocks for the viser viewer: the terrain mesh, vehicle meshes, goal markers, trails.

Everything here takes a viser ``SceneApi`` (``server.scene``) and returns handles; nothing keeps global
state. Poses follow vwarp's conventions (world frame x forward, y left, z up; quaternions **xyzw**) and
are converted to viser's wxyz order here.
"""

from __future__ import annotations

import numpy as np

from ..rollout import quat_xyzw_to_wxyz

#: Episode colours (RGB 0-255), cycled.
PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
    (127, 127, 127),
)

# +90 deg about x: viser's cylinders have their axis along z; a wheel's axle is the wheel frame's y axis.
_AXLE_WXYZ = (float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0)


def episode_color(k: int) -> tuple[int, int, int]:
    return PALETTE[k % len(PALETTE)]


def colormap(values: np.ndarray, vmin: float, vmax: float, cmap: str = "viridis", lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """RGB uint8 colours (..., 3) of ``values`` mapped linearly from [vmin, vmax] onto ``cmap`` (sub-range [lo, hi])."""
    from matplotlib import colormaps

    v = np.asarray(values, dtype=np.float64)
    span = vmax - vmin if vmax > vmin else 1.0
    t = np.clip((v - vmin) / span, 0.0, 1.0)
    rgba = colormaps[cmap](lo + (hi - lo) * t)
    return (np.asarray(rgba)[..., :3] * 255.0 + 0.5).astype(np.uint8)


def terrain_grid(heights: np.ndarray, size_x: float, size_y: float, max_vertices: int = 160_000):
    """Vertices (V, 3) and counter-clockwise (seen from above) triangles (F, 3) of a height map.

    ``heights`` is (nx, ny) with axis 0 along +x and vertices spanning ``size_x x size_y`` centred at the
    origin (vwarp's :class:`~vwarp.terrain.ElevationMap` convention). Maps with more than
    ``max_vertices`` vertices are subsampled by a whole stride (the last row and column are kept).
    """
    h = np.asarray(heights, dtype=np.float32)
    if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"heights must be a 2-D map of at least 2 x 2, got shape {h.shape}")
    nx, ny = h.shape
    stride = 1
    while (((nx - 1) // stride) + 1) * (((ny - 1) // stride) + 1) > max_vertices:
        stride += 1
    ii = np.unique(np.r_[np.arange(0, nx, stride), nx - 1])
    jj = np.unique(np.r_[np.arange(0, ny, stride), ny - 1])
    hs = h[np.ix_(ii, jj)]
    xs = -0.5 * size_x + ii * (size_x / (nx - 1))
    ys = -0.5 * size_y + jj * (size_y / (ny - 1))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([X.ravel(), Y.ravel(), hs.ravel()], axis=1).astype(np.float32)
    mx, my = hs.shape
    idx = np.arange(mx * my).reshape(mx, my)
    v00, v10, v01, v11 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)]).astype(np.uint32)
    return vertices, faces


def terrain_colors(z: np.ndarray, z_range: tuple[float, float]) -> np.ndarray:
    """Vertex colours by height: dark green-brown lows to pale highs (matplotlib ``terrain``, land part)."""
    return colormap(z, z_range[0], z_range[1], "terrain", 0.25, 0.95)


def srgb_to_linear_u8(rgb: np.ndarray) -> np.ndarray:
    """sRGB colours (uint8) to linear ones: glTF vertex colours (COLOR_0) are linear, and three.js shows
    them gamma-encoded again, so sRGB values passed unchanged would look washed out."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return (lin * 255.0 + 0.5).astype(np.uint8)


def terrain_trimesh(heights: np.ndarray, size_x: float, size_y: float, z_range: tuple[float, float] | None = None, max_vertices: int = 160_000):
    """A ``trimesh.Trimesh`` of the height map with per-vertex colours by height (for ``add_mesh_trimesh``)."""
    import trimesh

    vertices, faces = terrain_grid(heights, size_x, size_y, max_vertices)
    z = vertices[:, 2]
    zr = z_range if z_range is not None else (float(z.min()), float(z.max()))
    rgb = srgb_to_linear_u8(terrain_colors(z, zr))
    rgba = np.concatenate([rgb, np.full((rgb.shape[0], 1), 255, np.uint8)], axis=1)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=rgba, process=False)
    _ = mesh.vertex_normals  # computed now so that the GLB carries smooth normals
    return mesh


def add_terrain(scene, name: str, heights: np.ndarray, size_x: float, size_y: float, z_range=None, position=(0.0, 0.0, 0.0)):
    """Add the height map as a mesh coloured by height; returns the handle (a GLB node)."""
    mesh = terrain_trimesh(heights, size_x, size_y, z_range)
    return scene.add_mesh_trimesh(name, mesh, position=position, cast_shadow=False, receive_shadow=True)


class VehicleNodes:
    """The scene nodes of one vehicle: a chassis frame at the CG pose with the body box as its child,
    and four wheel frames at their world poses, each with a tyre cylinder (axle along the frame's y) and
    a spoke bar that shows the wheel's spin.

    ``chassis.position`` / ``chassis.wxyz`` are the recorded CG pose exactly (quaternion reordered to wxyz).
    """

    def __init__(self, scene, root: str, body_size, body_offset, wheel_radius: float, wheel_width: float, color=(31, 119, 180)):
        L, W, H = (float(v) for v in body_size)
        r, w = float(wheel_radius), float(wheel_width)
        self.root = root
        self.chassis = scene.add_frame(f"{root}/chassis", show_axes=False)
        self.body = scene.add_box(f"{root}/chassis/body", color=color, dimensions=(L, W, H), position=tuple(float(v) for v in body_offset))
        # a dark band at the front of the body so that the heading is visible
        off = np.asarray(body_offset, dtype=np.float64)
        self.nose = scene.add_box(
            f"{root}/chassis/nose",
            color=(40, 40, 40),
            dimensions=(0.12 * L, 1.01 * W, 0.5 * H),
            position=(float(off[0] + 0.44 * L), float(off[1]), float(off[2] + 0.26 * H)),
        )
        self.wheels = []
        for i in range(4):
            frame = scene.add_frame(f"{root}/wheel_{i}", show_axes=False)
            scene.add_cylinder(f"{root}/wheel_{i}/tyre", radius=r, height=w, color=(30, 30, 30), radial_segments=24, wxyz=_AXLE_WXYZ)
            scene.add_box(f"{root}/wheel_{i}/spoke", color=(200, 200, 200), dimensions=(0.25 * r, 1.04 * w, 1.7 * r))
            self.wheels.append(frame)

    def set_pose(self, pos, quat_xyzw, wheels) -> None:
        """Place the chassis at ``pos`` (3,) / ``quat_xyzw`` (4,) and the wheels at ``wheels`` (4, 7)."""
        self.chassis.position = np.asarray(pos, dtype=np.float64)
        self.chassis.wxyz = quat_xyzw_to_wxyz(np.asarray(quat_xyzw, dtype=np.float64))
        wh = np.asarray(wheels, dtype=np.float64)
        for i, f in enumerate(self.wheels):
            f.position = wh[i, :3]
            f.wxyz = quat_xyzw_to_wxyz(wh[i, 3:7])


def add_goal(scene, name: str, position, radius: float, color=(46, 204, 64), pole_height: float = 0.3):
    """Goal marker: a translucent disc of the success radius with a pole and a ball on top; returns the root frame."""
    root = scene.add_frame(name, show_axes=False, position=tuple(float(v) for v in position))
    scene.add_cylinder(f"{name}/disc", radius=float(radius), height=0.01 * pole_height, color=color, opacity=0.35, position=(0.0, 0.0, 0.005 * pole_height))
    scene.add_cylinder(f"{name}/pole", radius=0.03 * pole_height, height=pole_height, color=(240, 240, 240), position=(0.0, 0.0, 0.5 * pole_height))
    scene.add_icosphere(f"{name}/ball", radius=0.08 * pole_height, color=color, position=(0.0, 0.0, pole_height))
    return root


def trail_segments(pos: np.ndarray, values: np.ndarray, vmin: float, vmax: float, cmap: str, per: str = "frame"):
    """Line segments (S, 2, 3) along ``pos`` (F, 3) and their colours (S, 2, 3).

    ``per="frame"``: ``values`` (F,) colour the segment end points; ``per="step"``: ``values`` (F-1,)
    colour whole segments.
    """
    pos = np.asarray(pos, dtype=np.float32)
    if pos.shape[0] < 2:
        pos = np.concatenate([pos, pos + np.float32(1e-4)])
        values = np.concatenate([np.asarray(values)[:1]] * 2) if per == "frame" else np.asarray(values)[:1]
    seg = np.stack([pos[:-1], pos[1:]], axis=1)
    v = np.asarray(values, dtype=np.float64)
    if per == "frame":
        c = np.stack([colormap(v[:-1], vmin, vmax, cmap), colormap(v[1:], vmin, vmax, cmap)], axis=1)
    else:
        cs = colormap(v[: seg.shape[0]], vmin, vmax, cmap)
        c = np.stack([cs, cs], axis=1)
    return seg, c
