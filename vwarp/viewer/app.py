"""``ViewerApp``: the viser server, the scene handles and the GUI of vwarp's web viewer.

Scene tree (node names)::

    /terrain                        the level shown, a mesh coloured by height (overlay layout)
    /episodes/ep<k>                 one group per episode (offset along y in the side-by-side layout)
    /episodes/ep<k>/terrain         the episode's own level (side-by-side layout only)
    /episodes/ep<k>/chassis         frame at the CG pose (position, wxyz = the recorded pose)
    /episodes/ep<k>/chassis/body    the body box (offset from the CG as in the simulator)
    /episodes/ep<k>/wheel_<i>       frames at the recorded wheel poses, with tyre and spoke
    /episodes/ep<k>/goal            goal disc (success radius), pole and ball
    /episodes/ep<k>/trail           the trajectory as line segments coloured by speed / reward / episode

The app is usable without a browser (tests drive it through its methods and read the handles); every
GUI control calls one of these methods. Threads: GUI callbacks (viser's pool), the playback clock, the
plot renderer and a live run share ``self._lock`` for scene changes.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..rollout import Rollout, record_rollout
from . import plots as P
from .playback import SPEEDS, Playback, parse_speed
from .scene import VehicleNodes, add_goal, episode_color, terrain_trimesh, trail_segments

TRAIL_MODES = ("speed", "reward", "episode")
LAYOUTS = ("overlay", "side by side")


@dataclass
class EpisodeNodes:
    """Handles of one episode's scene nodes."""

    index: int
    group: object
    vehicle: VehicleNodes
    goal: object
    trail: object | None = None
    terrain: object | None = None


@dataclass
class Controller:
    """A policy or planner the live mode can run: ``act(obs, env) -> actions``; ``needs_encoder``: it
    reads the SWAE latent (the live env is then built with its encoder)."""

    act: Callable
    needs_encoder: bool = False


def _live_key(num_envs: int, needs_encoder: bool, terrain) -> tuple:
    """Key of a live-mode env: its vehicle count, whether it computes latents, and its terrain set."""
    return int(num_envs), bool(needs_encoder), id(terrain)


class ViewerApp:
    """The viewer: a viser server bound to ``host:port`` (127.0.0.1 unless told otherwise).

    Args:
        host, port: where to listen (``port=0``: any free port; :attr:`port` tells which).
        terrain: a :class:`~vwarp.terrain.TerrainSet` for the level slider when no rollout is shown, and for the
            live mode (default: the shown rollout's). A rollout is always drawn on its own terrain: rebuilt from
            its base maps, else its stored level maps.
        preset: vehicle/task preset of the live mode (default: the rollout's, else ``"v4w"``).
        rollouts: rollouts to show, as ``[(name, Rollout), ...]`` or a single :class:`Rollout`.
        controllers: live-mode controllers by name (default: ``straight-to-goal``).
        metrics: a run's ``metrics.csv`` (path or the dict of :func:`vwarp.viewer.plots.read_metrics`)
            for the curriculum heatmap.
        env_factory: ``env_factory(num_envs, level, needs_encoder) -> env`` for the live mode (default:
            :func:`vwarp.viewer.sources.make_env` on ``terrain``).
        level: the level shown first.
        live_envs: default number of vehicles of a live run.
        out_dir: where "save" writes files.
        plots: render matplotlib plots into the GUI (off for quick tests).
        lighting: ``"fast"`` (default): a hemisphere light and viser's directional lights, no environment
            map, which software WebGL (no GPU, headless browsers) renders in about a second;
            ``"studio"``: viser's default HDRI environment map (nicer on a GPU, ~10 s to first frame in
            software rendering).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        terrain=None,
        preset: str | None = None,
        rollouts=None,
        controllers: dict | None = None,
        metrics=None,
        env_factory: Callable | None = None,
        level: int | None = None,
        live_envs: int = 4,
        out_dir=".",
        label: str = "vwarp viewer",
        plots: bool = True,
        verbose: bool = False,
        terrain_name: str = "",
        lighting: str = "fast",
    ):
        import viser

        if lighting not in ("fast", "studio"):
            raise ValueError(f"lighting must be 'fast' or 'studio', got {lighting!r}")

        self._lock = threading.RLock()
        self._tl = threading.local()
        self._stopped = False
        self.playback = None
        self._plot_thread = None
        self._plot_event = threading.Event()
        self._live_thread = None
        self._live_stop = threading.Event()
        self.server = viser.ViserServer(host=host, port=port, label=label, verbose=verbose)
        try:
            self._setup(host, terrain, terrain_name, preset, rollouts, controllers, metrics, env_factory, level, live_envs, out_dir, plots, lighting)
        except BaseException:
            self.stop()  # no server, playback or plot thread outlives a failed start
            raise

    def _setup(self, host, terrain, terrain_name, preset, rollouts, controllers, metrics, env_factory, level, live_envs, out_dir, plots, lighting) -> None:
        self.host = host
        self.scene = self.server.scene
        self.out_dir = Path(out_dir)
        self._app_terrain = terrain
        self._rollout_terrains: dict[int, object] = {}  # id(rollout) -> its TerrainSet (None: only level maps stored)
        self._live_shown_terrain = None  # the terrain of the live run on screen (no rollout shown then)
        self.terrain_name = terrain_name
        self.preset = preset
        self.rollouts: list[tuple[str, Rollout]] = []
        self.rollout: Rollout | None = None
        self.episodes: list[EpisodeNodes] = []
        self.terrain_node = None
        self.level = 0
        self.frame = 0
        self.selected = "all"
        self.layout = LAYOUTS[0]
        self.trail_mode = TRAIL_MODES[0]
        self.show_trails = True
        self._mesh_cache: dict[tuple, object] = {}
        self._camera_set = False
        self.controllers: dict[str, Controller] = {}
        for name, c in (controllers or {}).items():
            self.controllers[name] = c if isinstance(c, Controller) else Controller(c, False)
        if not self.controllers:
            from ..train import straight_to_goal

            self.controllers["straight-to-goal"] = Controller(straight_to_goal, False)
        self.env_factory = env_factory
        self._live_envs: dict[tuple, object] = {}
        self._live_count = 0
        self.live_status = "idle"
        self.metrics = None
        self._plots_enabled = plots
        self.plot_image = None
        self.curriculum_image = None

        if lighting == "fast":
            self.scene.configure_environment_map(None)
            self.scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(110, 100, 80), intensity=1.8, position=(0.0, 0.0, 1.0))
        self.playback = Playback(1, 0.1, self._on_playback_frame)
        self._build_gui(live_envs)
        if self._plots_enabled:
            self._plot_thread = threading.Thread(target=self._plot_worker, name="vwarp-plots", daemon=True)
            self._plot_thread.start()

        if isinstance(rollouts, Rollout):
            rollouts = [("rollout", rollouts)]
        for name, r in rollouts or []:
            self.add_rollout(r, name, show=False)
        if self.rollouts:
            self.show_rollout(0)
        if level is not None or self.rollout is None:
            if self._num_levels() > 0:
                self.show_level(level if level is not None else self.level)
        if metrics is not None:
            self.show_metrics(metrics)

    # ------------------------------------------------------------------ server
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        h = self.host
        if h in ("0.0.0.0", "", "::"):
            h = "localhost"
        return f"http://{h}:{self.port}"

    def stop(self) -> None:
        """Stop the live run, the playback clock, the plot thread and the server (frees the port)."""
        if self._stopped:
            return
        self._stopped = True
        self.stop_live(wait=True)
        if self.playback is not None:
            self.playback.stop()
        self._plot_event.set()
        if self._plot_thread is not None:
            self._plot_thread.join(timeout=5.0)
        self.server.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

    def node(self, name: str):
        """The scene handle named ``name`` (e.g. ``"/episodes/ep0/chassis"``), or None."""
        return self.scene._handle_from_node_name.get(name)

    def node_names(self) -> list[str]:
        return sorted(self.scene._handle_from_node_name)

    # ------------------------------------------------------------------ helpers
    def _quiet(self):
        app = self

        class _Q:
            def __enter__(self):
                app._tl.quiet = getattr(app._tl, "quiet", 0) + 1

            def __exit__(self, *exc):
                app._tl.quiet -= 1

        return _Q()

    def _is_quiet(self) -> bool:
        return getattr(self._tl, "quiet", 0) > 0

    @property
    def terrain(self):
        """The terrain set of what is shown: the shown rollout's own (rebuilt from its base maps; None when it stores
        only level maps), else the one the viewer was given."""
        if self.rollout is not None:
            return self._rollout_terrains.get(id(self.rollout))
        return self._live_shown_terrain if self._live_shown_terrain is not None else self._app_terrain

    def _live_terrain(self):
        """The terrain set of the live mode: the viewer's, else the shown rollout's."""
        return self._app_terrain if self._app_terrain is not None else self.terrain

    def _num_levels(self) -> int:
        if self.terrain is not None:
            return int(self.terrain.num_levels)
        if self.rollout is not None:
            return int(self.rollout.num_levels)
        return 0

    def _size(self) -> tuple[float, float]:
        if self.terrain is not None:
            return float(self.terrain.size_x), float(self.terrain.size_y)
        r = self.rollout
        return float(r.terrain_size[0]), float(r.terrain_size[1])

    def _z_range(self) -> tuple[float, float]:
        if self.terrain is not None:
            lo = float(min(self.terrain.flat_map.heights.min(), self.terrain.rugged_map.heights.min()))
            hi = float(max(self.terrain.flat_map.heights.max(), self.terrain.rugged_map.heights.max()))
        elif self.rollout is not None:
            maps = [self.rollout.heights] + [m for m in (self.rollout.base_flat, self.rollout.base_rugged) if m is not None]
            lo, hi = float(min(m.min() for m in maps)), float(max(m.max() for m in maps))
        else:
            lo, hi = 0.0, 1.0
        return lo, hi if hi > lo else lo + 1.0

    def level_heights(self, level: int) -> np.ndarray:
        """Heights (nx, ny) of ``level`` (from the terrain set, else from the current rollout)."""
        if self.terrain is not None:
            return np.asarray(self.terrain.level_map(int(level)).heights)
        if self.rollout is not None:
            return self.rollout.level_heights(int(level))
        raise ValueError("no terrain: load a rollout or pass a TerrainSet")

    def _terrain_mesh(self, level: int):
        key = (id(self.terrain), id(self.rollout) if self.terrain is None else 0, int(level))
        mesh = self._mesh_cache.get(key)
        if mesh is None:
            sx, sy = self._size()
            mesh = terrain_trimesh(self.level_heights(level), sx, sy, self._z_range())
            if len(self._mesh_cache) > 8:
                self._mesh_cache.pop(next(iter(self._mesh_cache)))
            self._mesh_cache[key] = mesh
        return mesh

    def _fit_camera(self) -> None:
        if self._camera_set:
            return
        sx, sy = self._size()
        lo, hi = self._z_range()
        look = np.array([0.0, 0.0, 0.5 * (lo + hi)])
        # from the right-hand side of the course (-y), a little behind the start, ~40 deg down, far
        # enough to see the whole map; the target is shifted so that the map sits left of the GUI panel
        d = np.array([-0.35, -1.0, 0.85])
        d /= np.linalg.norm(d)
        right = np.cross(-d, [0.0, 0.0, 1.0])
        look = look + 0.12 * max(sx, sy) * right / np.linalg.norm(right)
        pos = look + d * (0.95 * max(sx, sy) + 0.4 * min(sx, sy))
        self.server.initial_camera.look_at = tuple(float(v) for v in look)
        self.server.initial_camera.position = tuple(float(v) for v in pos)
        self._camera_set = True

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, live_envs: int) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.gui_info = gui.add_markdown("**vwarp viewer** — nothing loaded yet")
        with gui.add_folder("Terrain"):
            self.gui_level = gui.add_slider("level", min=0, max=1, step=1, initial_value=0)
            self.gui_terrain_info = gui.add_markdown("")
        with gui.add_folder("Episodes"):
            self.gui_rollout = gui.add_dropdown("rollout", ("(none)",), initial_value="(none)")
            self.gui_episode = gui.add_dropdown("episode", ("all",), initial_value="all")
            self.gui_layout = gui.add_dropdown("layout", LAYOUTS, initial_value=LAYOUTS[0])
            self.gui_trail_mode = gui.add_dropdown("trail colour", TRAIL_MODES, initial_value=TRAIL_MODES[0])
            self.gui_trails = gui.add_checkbox("show trails", True)
            self.gui_episode_info = gui.add_markdown("")
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_button("Play / pause")
            self.gui_frame = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
            self.gui_speed = gui.add_dropdown("speed", SPEEDS, initial_value="1x")
            self.gui_loop = gui.add_checkbox("loop", True)
            self.gui_time = gui.add_markdown("t = 0.0 s")
        with gui.add_folder("Live"):
            self.gui_controller = gui.add_dropdown("controller", tuple(self.controllers), initial_value=next(iter(self.controllers)))
            self.gui_live_envs = gui.add_number("vehicles", initial_value=int(live_envs), min=1, max=16, step=1)
            self.gui_live_start = gui.add_button("Run on this level")
            self.gui_live_stop = gui.add_button("Stop")
            self.gui_live_status = gui.add_markdown("live: idle")
        with gui.add_folder("Episode plots"):
            if self._plots_enabled:
                self.plot_image = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="roll, pitch, speed, reward", format="png")
        with gui.add_folder("Training curriculum", expand_by_default=True) as f:
            self.gui_training_folder = f
            self.gui_training_info = gui.add_markdown("no run loaded (pass --run RUN_DIR)")
        with gui.add_folder("Save / share", expand_by_default=False):
            self.gui_save_name = gui.add_text("file name", "vwarp_scene")
            self.gui_save_rollout = gui.add_button("Save rollout (.npz)")
            self.gui_save_scene = gui.add_button("Save scene (.viser + .html)")
            self.gui_save_status = gui.add_markdown("")

        @self.gui_level.on_update
        def _(event):
            if self._is_quiet():
                return
            try:
                self.show_level(int(self.gui_level.value))
            except ValueError as e:  # e.g. a level the shown rollout stores no map of: the slider goes back
                with self._quiet():
                    self.gui_level.value = self.level
                self.gui_terrain_info.content = f"{e}"

        @self.gui_rollout.on_update
        def _(event):
            if self._is_quiet():
                return
            names = [n for n, _ in self.rollouts]
            if self.gui_rollout.value in names:
                self.show_rollout(names.index(self.gui_rollout.value))

        @self.gui_episode.on_update
        def _(event):
            if not self._is_quiet():
                self.select_episode(self._episode_from_label(self.gui_episode.value))

        @self.gui_layout.on_update
        def _(event):
            if not self._is_quiet():
                self.set_layout(self.gui_layout.value)

        @self.gui_trail_mode.on_update
        def _(event):
            if not self._is_quiet():
                self.set_trail_mode(self.gui_trail_mode.value)

        @self.gui_trails.on_update
        def _(event):
            if not self._is_quiet():
                self.set_show_trails(bool(self.gui_trails.value))

        @self.gui_play.on_click
        def _(event):
            self.toggle_play()

        @self.gui_frame.on_update
        def _(event):
            if not self._is_quiet():
                self.playback.pause()
                self.set_frame(int(self.gui_frame.value))

        @self.gui_speed.on_update
        def _(event):
            self.playback.speed = parse_speed(self.gui_speed.value)

        @self.gui_loop.on_update
        def _(event):
            self.playback.loop = bool(self.gui_loop.value)

        @self.gui_live_start.on_click
        def _(event):
            self.start_live(self.gui_controller.value, int(self.gui_level.value), int(self.gui_live_envs.value))

        @self.gui_live_stop.on_click
        def _(event):
            self.stop_live()

        @self.gui_save_rollout.on_click
        def _(event):
            self._save_clicked(event, scene=False)

        @self.gui_save_scene.on_click
        def _(event):
            self._save_clicked(event, scene=True)

    def _plots_gui_image(self, img: np.ndarray):
        if self.plot_image is not None:
            self.plot_image.image = img

    # ------------------------------------------------------------------ terrain
    def show_level(self, level: int) -> None:
        """Show ``level``'s terrain (overlay layout) and move the level slider there."""
        n = self._num_levels()
        if n <= 0:
            raise ValueError("no terrain to show")
        level = int(level)
        if not 0 <= level < n:
            raise ValueError(f"level {level} outside [0, {n - 1}]")
        with self._lock:
            mesh = self._terrain_mesh(level)  # raises for a level the shown rollout has no map of: nothing changes
            self.level = level
            self.terrain_node = self.scene.add_mesh_trimesh("/terrain", mesh, cast_shadow=False, receive_shadow=True, visible=self.layout == LAYOUTS[0])
            with self._quiet():
                self.gui_level.max = max(1, n - 1)
                self.gui_level.value = level
            sx, sy = self._size()
            h = self.level_heights(level)
            w = level / float(n - 1) if n > 1 else 0.0
            name = self.terrain_name or (self.rollout.meta.get("terrain_name") if self.rollout is not None else "") or "terrain"
            self.gui_terrain_info.content = f"{name}: level {level} of {n - 1} (weight {w:.2f}), {sx:g} x {sy:g} m, {h.shape[0]} x {h.shape[1]} px, z {h.min():.2f} to {h.max():.2f} m"
            self._fit_camera()

    # ------------------------------------------------------------------ rollouts
    def add_rollout(self, rollout: Rollout, name: str | None = None, show: bool = True) -> str:
        """Add a rollout to the rollout picker (and show it); returns its (unique) name."""
        with self._lock:
            names = [n for n, _ in self.rollouts]
            base = name or f"rollout {len(self.rollouts)}"
            name, i = base, 1
            while name in names:
                i += 1
                name = f"{base} ({i})"
            self.rollouts.append((name, rollout))
            with self._quiet():
                self.gui_rollout.options = tuple(n for n, _ in self.rollouts)
            if rollout.base_flat is not None and rollout.base_rugged is not None:
                try:
                    self._rollout_terrains[id(rollout)] = rollout.terrain_set("cpu")
                except Exception as e:  # the viewer still works from the stored maps
                    print(f"(vwarp.viewer) cannot rebuild the terrain set from the rollout: {e}")
            if self.preset is None and rollout.preset:
                self.preset = rollout.preset
        if show:
            self.show_rollout(len(self.rollouts) - 1)
        return name

    def load_rollout(self, rollout: Rollout, name: str | None = None) -> str:
        """Add ``rollout`` and show it (frame 0)."""
        return self.add_rollout(rollout, name, show=True)

    def show_rollout(self, index: int) -> None:
        """Build the scene of rollout ``index``: one group per episode, goal markers, trails; frame 0."""
        with self._lock:
            name, r = self.rollouts[index]
            self.playback.pause()
            self.rollout = r
            with self._quiet():
                self.gui_rollout.value = name
            self._clear_episodes()
            self.selected = "all"
            labels = ["all"] + [self._episode_label(e) for e in range(r.num_episodes)]
            with self._quiet():
                self.gui_episode.options = tuple(labels)
                self.gui_episode.value = "all"
            self._make_episode_nodes(r.num_episodes, r.body_size, r.body_offset, float(r.wheel_size[0]), float(r.wheel_size[1]), r.goal, r.level, r.success_radius)
            self._apply_layout()
            self._update_trails()
            self.playback.reset(r.num_frames, r.dt)
            with self._quiet():
                self.gui_frame.max = max(1, r.num_frames - 1)
            self.set_frame(0)
            self.show_level(int(r.level[0]))
            outcomes = ", ".join(f"{o}: {int((r.outcome == o).sum())}" for o in np.unique(r.outcome))
            self.gui_info.content = f"**{name}** — {r.method or 'controller ?'} on {r.preset or '?'}, {r.num_episodes} episode(s), {r.num_steps} steps ({outcomes})"
            self._update_episode_info()
        self.request_plot()

    def _episode_label(self, e: int) -> str:
        r = self.rollout
        return f"{e}: level {int(r.level[e])}, {r.outcome[e]}, {int(r.length[e]) * r.dt:.1f} s"

    def _episode_from_label(self, label: str):
        if label == "all":
            return "all"
        return int(str(label).split(":")[0])

    def _clear_episodes(self) -> None:
        root = self.node("/episodes")
        if root is not None:
            root.remove()
        self.episodes = []

    def _goal_z(self, level: int, gx: float, gy: float) -> float:
        from ..rollout import _bilinear

        sx, sy = self._size()
        return float(_bilinear(self.level_heights(level), sx, sy, gx, gy))

    def _make_episode_nodes(self, n, body_size, body_offset, wheel_radius, wheel_width, goals, levels, success_radius) -> None:
        self.scene.add_frame("/episodes", show_axes=False)
        pole = 1.5 * float(body_size[2]) + 2.0 * wheel_radius
        for e in range(n):
            root = f"/episodes/ep{e}"
            group = self.scene.add_frame(root, show_axes=False)
            veh = VehicleNodes(self.scene, root, body_size, body_offset, wheel_radius, wheel_width, color=episode_color(e))
            gx, gy = float(goals[e][0]), float(goals[e][1])
            goal = add_goal(self.scene, f"{root}/goal", (gx, gy, self._goal_z(int(levels[e]), gx, gy)), max(float(success_radius), 0.05 * pole), color=episode_color(e), pole_height=pole)
            self.episodes.append(EpisodeNodes(e, group, veh, goal))

    # ------------------------------------------------------------------ frames and playback
    def set_frame(self, frame: int) -> int:
        """Put every vehicle at its pose of ``frame`` (clamped); moves the time slider; returns the frame."""
        with self._lock:  # the rollout and its episode nodes change together (show_rollout holds the lock)
            r = self.rollout
            if r is None:
                return 0
            f = min(max(int(frame), 0), r.num_frames - 1)
            self.frame = f
            self.playback.seek(f, notify=False)
            for ep in self.episodes:
                e = ep.index
                ep.vehicle.set_pose(r.pos[f, e], r.quat[f, e], r.wheels[f, e])
            with self._quiet():
                self.gui_frame.value = f
            self.gui_time.content = f"t = {f * r.dt:.1f} s of {r.num_steps * r.dt:.1f} s (frame {f} / {r.num_frames - 1})"
        self.request_plot()
        return f

    def _on_playback_frame(self, f: int) -> None:
        self.set_frame(f)

    def play(self) -> None:
        self.playback.play()

    def pause(self) -> None:
        self.playback.pause()

    def toggle_play(self) -> bool:
        return self.playback.toggle()

    # ------------------------------------------------------------------ episodes, layout, trails
    def select_episode(self, which) -> None:
        """Show every episode (``"all"``) or only episode ``which`` (and its level's terrain)."""
        with self._lock:
            self.selected = which
            for ep in self.episodes:
                ep.group.visible = which == "all" or ep.index == which
            if which != "all" and self.rollout is not None:
                lv = int(self.rollout.level[which])
                if lv != self.level:
                    self.show_level(lv)
            with self._quiet():
                self.gui_episode.value = "all" if which == "all" else self._episode_label(which)
            self._update_episode_info()
        self.request_plot()

    def _update_episode_info(self) -> None:
        r = self.rollout
        if r is None:
            return
        eps = range(r.num_episodes) if self.selected == "all" else [self.selected]
        lines = []
        for e in eps:
            c = "#%02x%02x%02x" % episode_color(e)
            lines.append(f"<span style='color:{c}'>■</span> ep {e}: level {int(r.level[e])}, **{r.outcome[e]}** after {int(r.length[e]) * r.dt:.1f} s, return {float(r.rewards[:, e].sum()):.1f}")
        self.gui_episode_info.content = "  \n".join(lines[:16]) + ("  \n..." if len(lines) > 16 else "")

    def set_layout(self, layout: str) -> None:
        """``"overlay"``: every episode on the one terrain; ``"side by side"``: each on its own copy of its level."""
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        with self._lock:
            self.layout = layout
            with self._quiet():
                self.gui_layout.value = layout
            self._apply_layout()

    def _apply_layout(self) -> None:
        tiled = self.layout == LAYOUTS[1]
        if self.terrain_node is not None:
            self.terrain_node.visible = not tiled
        if not self.episodes:
            return
        sx, sy = self._size()
        n = len(self.episodes)
        gap = 1.1 * sy
        for ep in self.episodes:
            if tiled:
                ep.group.position = (0.0, (ep.index - 0.5 * (n - 1)) * gap, 0.0)
                if ep.terrain is None and self.rollout is not None:
                    lv = int(self.rollout.level[ep.index])
                    ep.terrain = self.scene.add_mesh_trimesh(f"{ep.group.name}/terrain", self._terrain_mesh(lv), cast_shadow=False, receive_shadow=True)
            else:
                ep.group.position = (0.0, 0.0, 0.0)
                if ep.terrain is not None:
                    ep.terrain.remove()
                    ep.terrain = None

    def set_trail_mode(self, mode: str) -> None:
        if mode not in TRAIL_MODES:
            raise ValueError(f"trail colour must be one of {TRAIL_MODES}, got {mode!r}")
        with self._lock:
            self.trail_mode = mode
            with self._quiet():
                self.gui_trail_mode.value = mode
            self._update_trails()

    def set_show_trails(self, show: bool) -> None:
        with self._lock:
            self.show_trails = bool(show)
            for ep in self.episodes:
                if ep.trail is not None:
                    ep.trail.visible = self.show_trails

    def trail_colors(self, e: int):
        """Segments and colours of episode ``e``'s trail in the current colour mode."""
        r = self.rollout
        n = int(r.length[e]) + 1
        pos = r.pos[:n, e]
        if self.trail_mode == "speed":
            v = r.speed[r.valid]
            hi = max(float(np.abs(v).max()) if v.size else 1.0, 1e-3)
            return trail_segments(pos, r.speed[:n, e], 0.0, hi, "plasma", per="frame")
        if self.trail_mode == "reward":
            steps_valid = r.valid[1:]
            v = r.rewards[steps_valid]
            m = float(np.percentile(np.abs(v), 95)) if v.size else 1.0
            return trail_segments(pos, r.rewards[: max(n - 1, 1), e], -max(m, 1e-6), max(m, 1e-6), "RdYlGn", per="step")
        seg, _ = trail_segments(pos, np.zeros(n), 0.0, 1.0, "viridis")
        return seg, np.broadcast_to(np.array(episode_color(e), np.uint8), seg.shape).copy()

    def _update_trails(self) -> None:
        if self.rollout is None:
            return
        for ep in self.episodes:
            seg, col = self.trail_colors(ep.index)
            ep.trail = self.scene.add_line_segments(f"{ep.group.name}/trail", seg, col, thickness=3.0, thickness_units="screen", visible=self.show_trails)

    # ------------------------------------------------------------------ plots
    def request_plot(self) -> None:
        if self._plots_enabled:
            self._plot_event.set()

    def _plot_worker(self) -> None:
        last_key = None
        while not self._stopped:
            self._plot_event.wait()
            self._plot_event.clear()
            if self._stopped:
                break
            r = self.rollout
            if r is None:
                continue
            key = (id(r), self.selected, self.frame)
            if key == last_key:
                continue
            last_key = key
            try:
                eps = None if self.selected == "all" else [self.selected]
                img = P.episode_plot(r, eps, frame=self.frame)
                self._plots_gui_image(img)
            except Exception as e:
                print(f"(vwarp.viewer) plot: {type(e).__name__}: {e}")
            time.sleep(0.25)  # at most ~4 renders a second during playback

    def render_episode_plot(self) -> np.ndarray:
        """The episode plot of the current selection and frame (synchronously; also for tests)."""
        eps = None if self.selected == "all" else [self.selected]
        img = P.episode_plot(self.rollout, eps, frame=self.frame)
        self._plots_gui_image(img)
        return img

    def show_metrics(self, metrics) -> np.ndarray:
        """Show a run's curriculum (q over levels across training) from ``metrics.csv`` or its dict."""
        m = P.read_metrics(metrics) if not isinstance(metrics, dict) else metrics
        self.metrics = m
        img = P.curriculum_plot(m)
        with self._lock:
            if self.curriculum_image is None:
                with self.gui_training_folder:
                    self.curriculum_image = self.server.gui.add_image(img, label="VertiSelector sampling distribution", format="png")
            else:
                self.curriculum_image.image = img
            q = m["q"]
            self.gui_training_info.content = f"{Path(m.get('path', '')).parent.name or 'run'}: {q.shape[0]} evaluation(s), {q.shape[1]} levels, last at {int(m['env_steps'][-1]) if np.isfinite(m['env_steps'][-1]) else '?'} env steps"
        return img

    # ------------------------------------------------------------------ live mode
    def add_live_env(self, env, needs_encoder: bool) -> None:
        """Let the live mode reuse ``env`` (a built :class:`~vwarp.env.nav_env.TerrainNavEnv`) for runs of its
        ``num_envs`` vehicles on its terrain; ``needs_encoder``: whether it computes the SWAE latents."""
        self._live_envs[_live_key(env.num_envs, needs_encoder, env.terrain)] = env

    def _live_env(self, num_envs: int, level: int, needs_encoder: bool):
        terrain = self._live_terrain()
        key = _live_key(num_envs, needs_encoder, terrain)
        env = self._live_envs.get(key)
        if env is None:
            if self.env_factory is not None:
                env = self.env_factory(int(num_envs), int(level), bool(needs_encoder))
            else:
                if terrain is None:
                    raise RuntimeError("the live mode needs a terrain set (pass --run/--checkpoint/--demo, or a rollout with its base maps)")
                from .sources import make_env

                env = make_env(self.preset or "v4w", terrain, int(num_envs), int(level), bool(needs_encoder))
            self._live_envs[key] = env
        return env

    @property
    def live_running(self) -> bool:
        return self._live_thread is not None and self._live_thread.is_alive()

    def start_live(self, controller: str | None = None, level: int | None = None, num_envs: int = 4, steps: int | None = None, realtime: bool = True) -> threading.Thread:
        """Run ``controller`` live on ``level`` with ``num_envs`` vehicles; the finished run becomes a rollout."""
        name = controller or next(iter(self.controllers))
        if name not in self.controllers:
            raise ValueError(f"unknown controller {name!r}; have {list(self.controllers)}")
        lv = self.level if level is None else int(level)
        live = self._live_terrain()
        n = int(live.num_levels) if live is not None else self._num_levels()
        if not 0 <= lv < max(n, 1):
            raise ValueError(f"level {lv} outside [0, {n - 1}]")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        if self.live_running:
            return self._live_thread
        self._live_stop.clear()
        self.playback.pause()
        self._live_thread = threading.Thread(target=self._live_run, args=(name, lv, int(num_envs), steps, realtime), name="vwarp-live", daemon=True)
        self._live_thread.start()
        return self._live_thread

    def stop_live(self, wait: bool = False) -> None:
        self._live_stop.set()
        t = self._live_thread
        if wait and t is not None:
            t.join(timeout=30.0)

    def _set_live_status(self, text: str) -> None:
        self.live_status = text
        try:
            self.gui_live_status.content = f"live: {text}"
        except Exception:
            pass

    def _live_run(self, name: str, level: int, num_envs: int, steps, realtime: bool) -> None:
        ctrl = self.controllers[name]
        try:
            self._set_live_status(f"building {num_envs} env(s) on level {level} ...")
            env = self._live_env(num_envs, level, ctrl.needs_encoder)
            env.fixed_level = int(level)
            env.reset()
            p = env.params
            goals = env.goals.detach().cpu().numpy()
            levels = env.levels.detach().cpu().numpy()
            with self._lock:
                self.rollout = None
                self._live_shown_terrain = env.terrain
                self._clear_episodes()
                self.selected = "all"
                if self.level != level and self._num_levels() > 0:
                    self.show_level(level)
                body_offset = (0.0, 0.0, p.ground_clearance + 0.5 * p.body_height - p.cg_height)
                self._make_episode_nodes(env.num_envs, (p.body_length, p.body_width, p.body_height), body_offset, p.wheel_radius, p.wheel_width, goals, levels, env.task.success_radius)
                self.layout = LAYOUTS[0]
                with self._quiet():
                    self.gui_layout.value = LAYOUTS[0]
                self._apply_layout()
                self.gui_info.content = f"**live**: {name} on level {level}, {env.num_envs} vehicle(s)"
                self.gui_episode_info.content = "live run in progress; it becomes a rollout when every episode has ended (or on Stop)"
            trails: list[list[np.ndarray]] = [[] for _ in range(env.num_envs)]
            t_next = [time.monotonic()]

            def on_step(step, fr):
                with self._lock:
                    for ep in self.episodes:
                        e = ep.index
                        if fr["active"][e]:
                            ep.vehicle.set_pose(fr["pos"][e], fr["quat"][e], fr["wheels"][e])
                            trails[e].append(fr["pos"][e].copy())
                    if step % 5 == 4:
                        for ep in self.episodes:
                            pts = np.asarray(trails[ep.index])
                            if len(pts) >= 2:
                                seg = np.stack([pts[:-1], pts[1:]], 1)
                                self.scene.add_line_segments(f"{ep.group.name}/trail", seg, episode_color(ep.index), thickness=3.0, thickness_units="screen")
                self._set_live_status(f"{name} on level {level}: step {step + 1}, {int(fr['active'].sum() - fr['done'].sum())} running")
                if realtime:
                    t_next[0] += env.dt / max(self.playback.speed, 1e-6)
                    delay = t_next[0] - time.monotonic()
                    if delay > 0:
                        self._live_stop.wait(delay)
                    else:
                        t_next[0] = time.monotonic()
                return self._live_stop.is_set()

            rollout = record_rollout(env, ctrl.act, steps=steps, reset=False, method=name, terrain_name=self.terrain_name, on_step=on_step)
            if self._stopped:
                return
            self._live_count += 1
            self.add_rollout(rollout, f"live {self._live_count}: {name}, level {level}")
            self._set_live_status(f"done: {', '.join(f'{o} {int((rollout.outcome == o).sum())}' for o in np.unique(rollout.outcome))} (now in the rollout picker)")
        except Exception as e:
            import traceback

            traceback.print_exc()
            self._set_live_status(f"failed: {type(e).__name__}: {e}")

    # ------------------------------------------------------------------ saving
    def save_rollout(self, path) -> Path:
        """Write the rollout shown to ``path`` (.npz)."""
        if self.rollout is None:
            raise ValueError("no rollout to save")
        return self.rollout.save(path)

    def record_scene(self, frames=None, realtime_speed: float | None = None) -> bytes:
        """Serialise the scene with the rollout's animation (``frames``: default all) as ``.viser`` bytes."""
        with self._lock:
            self.playback.pause()
            r = self.rollout
            current = self.frame
            serializer = self.server.get_scene_serializer()
            if r is not None:
                fr = range(r.num_frames) if frames is None else frames
                speed = realtime_speed or self.playback.speed
                for f in fr:
                    self.set_frame(f)
                    serializer.insert_sleep(r.dt / max(speed, 1e-6))
                self.set_frame(current)
            return serializer.serialize()

    def save_scene(self, path) -> tuple[Path, Path]:
        """Write the animated scene (the rollout shown, every frame) for sharing; returns both paths.

        * ``<path>.html``: standalone, one file (viser's client with the scene embedded): open it in any
          browser, no server or Python needed; it plays with viser's timeline (play, scrub, speed).
        * ``<path>.viser``: viser's recording format (``server.get_scene_serializer().serialize()``);
          serve it next to viser's client page (``site-packages/viser/client/build/index.html``, e.g.
          ``python -m http.server``) and open ``index.html?playbackPath=<name>.viser``.

        GUI panels (plots, controls) are not part of viser's recordings.
        """
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".viser", ".html") else path
        base.parent.mkdir(parents=True, exist_ok=True)
        data = self.record_scene()
        viser_path = base.with_name(base.name + ".viser")
        viser_path.write_bytes(data)
        html_path = base.with_name(base.name + ".html")
        html_path.write_text(scene_html(data))
        return viser_path, html_path

    def _save_clicked(self, event, scene: bool) -> None:
        name = (self.gui_save_name.value or "vwarp_scene").strip().replace("/", "_") or "vwarp_scene"
        try:
            if scene:
                vp, hp = self.save_scene(self.out_dir / name)
                msg = f"wrote `{vp}` and `{hp}`"
                if event is not None and event.client is not None:
                    event.client.send_file_download(hp.name, hp.read_bytes())
            else:
                p = self.save_rollout(self.out_dir / name)
                msg = f"wrote `{p}`"
                if event is not None and event.client is not None:
                    event.client.send_file_download(p.name, p.read_bytes())
        except Exception as e:
            msg = f"failed: {type(e).__name__}: {e}"
        self.gui_save_status.content = msg
        print(f"(vwarp.viewer) {msg}")


def scene_html(viser_bytes: bytes, dark_mode: bool = False) -> str:
    """A standalone HTML page: viser's client with the serialised scene embedded (as ``as_html`` does)."""
    import base64

    import viser

    client = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text()
    b64 = base64.b64encode(viser_bytes).decode("ascii")
    inject = f'<script>window.__VISER_EMBED_DATA__="{b64}";window.__VISER_EMBED_CONFIG__={{darkMode:{"true" if dark_mode else "false"}}};</script>'
    i = client.index("</head>")
    return client[:i] + inject + client[i:]
