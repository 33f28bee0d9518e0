"""The viser web viewer: server lifecycle, the client page, scene nodes at recorded poses, GUI-driven
changes, plots, saving, the live mode, the CLI, and a real headless-Chromium render of the terrain."""

import csv
import os
import shutil
import socket
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

viser = pytest.importorskip("viser", reason="the viewer needs viser (pip install -e '.[viewer]')")

from vwarp.rollout import load_rollout, quat_xyzw_to_wxyz, record_rollout  # noqa: E402
from vwarp.viewer.app import LAYOUTS, ViewerApp  # noqa: E402

CHROMIUM = "/usr/bin/chromium"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_free(port: int) -> bool:
    """Nothing listens on ``port``: a new server could bind it (SO_REUSEADDR, as servers do, so that
    closed connections still in TIME_WAIT do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def _connectable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def terrain():
    from vwarp.terrain import TerrainSet, flat_like, rock_testbed

    rugged = rock_testbed("v4w", seed=3, nx=96, ny=41, num_rocks=80)
    return TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=10, device="cpu")


@pytest.fixture(scope="module")
def rollout(terrain, tmp_path_factory):
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.train import straight_to_goal

    env = TerrainNavEnv(3, preset="v4w", terrain=terrain, device="cpu", encoder=False, fixed_level=3, seed=5)
    path = tmp_path_factory.mktemp("viewer") / "ro.npz"
    record_rollout(env, straight_to_goal, steps=60, path=path, terrain_name="test-rocks")
    return load_rollout(path)


@pytest.fixture(scope="module")
def app(rollout, tmp_path_factory):
    a = ViewerApp(port=0, rollouts=[("ro", rollout)], plots=False, out_dir=tmp_path_factory.mktemp("out"))
    yield a
    a.stop()


# ---------------------------------------------------------------------- server lifecycle
def test_server_starts_serves_the_client_and_stops(rollout):
    port = _free_port()
    a = ViewerApp(port=port, rollouts=rollout, plots=False)
    try:
        assert a.port == port
        assert a.server.get_host() == "127.0.0.1"  # not viser's all-interfaces default
        assert a.url == f"http://127.0.0.1:{port}"
        assert not _port_free(port)
        with urllib.request.urlopen(a.url + "/", timeout=10) as r:
            assert r.status == 200
            assert "text/html" in r.headers.get("Content-Type", "")
            body = r.read().decode("utf-8", "replace")
        assert "<title>Viser</title>" in body and 'content="Viser client"' in body
        assert len(body) > 10_000  # the bundled client, not an error page
    finally:
        a.stop()
    assert not a.playback._thread.is_alive()
    for _ in range(50):
        if _port_free(port):
            break
        time.sleep(0.1)
    assert _port_free(port), f"port {port} still bound after stop()"
    assert not _connectable(port)
    a.stop()  # idempotent


# ---------------------------------------------------------------------- scene nodes and poses
def test_rollout_nodes_at_recorded_poses(app, rollout):
    names = set(app.node_names())
    assert "/terrain" in names
    for e in range(rollout.num_episodes):
        for n in ("chassis", "chassis/body", "goal", "trail", *(f"wheel_{i}" for i in range(4))):
            assert f"/episodes/ep{e}/{n}" in names, n
    for f in (0, 17, rollout.num_frames - 1):
        assert app.set_frame(f) == f
        for e in range(rollout.num_episodes):
            ch = app.node(f"/episodes/ep{e}/chassis")
            np.testing.assert_allclose(ch.position, rollout.pos[f, e], atol=1e-6)
            np.testing.assert_allclose(ch.wxyz, quat_xyzw_to_wxyz(rollout.quat[f, e]), atol=1e-6)
            for i in range(4):
                w = app.node(f"/episodes/ep{e}/wheel_{i}")
                np.testing.assert_allclose(w.position, rollout.wheels[f, e, i, :3], atol=1e-6)
                np.testing.assert_allclose(w.wxyz, quat_xyzw_to_wxyz(rollout.wheels[f, e, i, 3:]), atol=1e-6)
    assert app.gui_frame.value == rollout.num_frames - 1
    # the body box sits at the simulator's body offset in the chassis frame, with the body's size
    body = app.node("/episodes/ep0/chassis/body")
    np.testing.assert_allclose(body.position, rollout.body_offset, atol=1e-6)
    np.testing.assert_allclose(body.dimensions, rollout.body_size, atol=1e-6)
    # goal marker on the goal
    g = app.node("/episodes/ep1/goal")
    np.testing.assert_allclose(g.position[:2], rollout.goal[1], atol=1e-6)
    # out-of-range frames are clamped
    assert app.set_frame(10_000) == rollout.num_frames - 1


def test_playback_advances_frames(app, rollout):
    app.set_frame(0)
    app.playback.speed = 8.0
    app.play()
    time.sleep(0.6)
    app.pause()
    f = app.frame
    assert 3 <= f < rollout.num_frames
    np.testing.assert_allclose(app.node("/episodes/ep0/chassis").position, rollout.pos[f, 0], atol=1e-6)
    app.playback.speed = 1.0
    # GUI-driven: moving the time slider moves the vehicles
    app.gui_frame.value = 5
    assert app.frame == 5
    np.testing.assert_allclose(app.node("/episodes/ep2/chassis").position, rollout.pos[5, 2], atol=1e-6)


def test_level_slider_changes_the_terrain(app, rollout, terrain):
    before = app.node("/terrain")
    app.gui_level.value = 7  # as the browser would
    assert app.level == 7
    after = app.node("/terrain")
    assert after is not before
    h = app.level_heights(7)
    np.testing.assert_allclose(h, terrain.level_map(7).heights, atol=1e-5)
    assert "level 7" in app.gui_terrain_info.content
    app.show_level(int(rollout.level[0]))
    with pytest.raises(ValueError):
        app.show_level(10)


def test_episode_picker_layout_and_trail_colours(app, rollout):
    app.select_episode(1)
    vis = [app.node(f"/episodes/ep{e}").visible for e in range(rollout.num_episodes)]
    assert vis == [False, True, False]
    app.gui_episode.value = "all"
    assert all(app.node(f"/episodes/ep{e}").visible for e in range(rollout.num_episodes))
    # side by side: each episode on its own terrain copy, offset along y
    app.set_layout(LAYOUTS[1])
    ys = [app.node(f"/episodes/ep{e}").position[1] for e in range(rollout.num_episodes)]
    assert len(set(np.round(ys, 6))) == rollout.num_episodes
    assert all(f"/episodes/ep{e}/terrain" in app.node_names() for e in range(rollout.num_episodes))
    assert not app.node("/terrain").visible
    # the chassis pose stays the recorded one, in its episode's frame
    app.set_frame(9)
    np.testing.assert_allclose(app.node("/episodes/ep2/chassis").position, rollout.pos[9, 2], atol=1e-6)
    app.set_layout(LAYOUTS[0])
    assert "/episodes/ep0/terrain" not in app.node_names() and app.node("/terrain").visible
    # trail colours follow the dropdown
    seg_s, col_s = app.trail_colors(0)
    app.gui_trail_mode.value = "reward"
    seg_r, col_r = app.trail_colors(0)
    np.testing.assert_allclose(seg_s, seg_r)
    assert seg_s.shape == (int(rollout.length[0]), 2, 3)
    assert not np.array_equal(col_s, col_r)
    np.testing.assert_array_equal(app.node("/episodes/ep0/trail").colors, col_r)
    app.set_trail_mode("speed")
    app.set_show_trails(False)
    assert not app.node("/episodes/ep0/trail").visible
    app.set_show_trails(True)


# ---------------------------------------------------------------------- plots
def _metrics_csv(path, levels=100, evals=6):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "env_steps", "wall_time_s", "train_success_rate", "test_successes", "test_trials"] + [f"q_{i:03d}" for i in range(levels)])
        for k in range(1, evals + 1):
            q = np.exp(-0.5 * ((np.arange(levels) - 10 * k) / 6.0) ** 2) + 0.01
            q /= q.sum()
            w.writerow([10 * k, 20480 * k, 3.0 * k, 0.1 * k, 5 * k, 50] + [f"{v:.5f}" for v in q])
    return path


def test_plots(app, tmp_path):
    img = app.render_episode_plot()
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 200
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # lines, not a blank image
    from vwarp.viewer.plots import read_metrics

    p = _metrics_csv(tmp_path / "metrics.csv")
    m = read_metrics(tmp_path)  # a run directory works too
    assert m["q"].shape == (6, 100)
    np.testing.assert_allclose(m["q"].sum(axis=1), 1.0, atol=1e-3)
    heat = app.show_metrics(p)
    assert heat.ndim == 3 and np.std(heat) > 10
    assert app.curriculum_image is not None and "6 evaluation(s)" in app.gui_training_info.content
    (tmp_path / "empty.csv").write_text("iteration,env_steps\n")
    with pytest.raises(ValueError):
        read_metrics(tmp_path / "empty.csv")


# ---------------------------------------------------------------------- saving
def test_save_rollout_and_scene(app, rollout, tmp_path):
    p = app.save_rollout(tmp_path / "again")
    assert p.suffix == ".npz"
    back = load_rollout(p)
    np.testing.assert_allclose(back.pos, rollout.pos)
    vp, hp = app.save_scene(tmp_path / "scene")
    data = vp.read_bytes()
    assert vp.suffix == ".viser" and len(data) > 10_000
    assert int.from_bytes(data[:8], "little") > len(data)  # viser's header: the uncompressed size
    html = hp.read_text()
    assert "__VISER_EMBED_DATA__" in html and "<title>Viser</title>" in html
    # the scene is back at the frame it showed
    np.testing.assert_allclose(app.node("/episodes/ep0/chassis").position, rollout.pos[app.frame, 0], atol=1e-6)


# ---------------------------------------------------------------------- live mode
def test_live_mode_runs_the_planner(terrain):
    a = ViewerApp(port=0, terrain=terrain, preset="v4w", level=3, plots=False)
    try:
        assert a.rollout is None and "/terrain" in a.node_names()
        t = a.start_live("straight-to-goal", level=2, num_envs=2, steps=12, realtime=False)
        t.join(timeout=120)
        assert not t.is_alive(), a.live_status
        assert a.live_status.startswith("done"), a.live_status
        assert len(a.rollouts) == 1 and a.rollouts[0][0].startswith("live 1")
        r = a.rollout
        assert r.num_episodes == 2 and r.num_steps <= 12 and np.all(r.level == 2) and a.level == 2
        f = r.num_frames - 1
        a.set_frame(f)
        np.testing.assert_allclose(a.node("/episodes/ep1/chassis").position, r.pos[f, 1], atol=1e-6)
        assert r.pos[f, 0, 0] > r.pos[0, 0, 0]  # it drove towards the goal
        with pytest.raises(ValueError):
            a.start_live("no-such-controller")
    finally:
        a.stop()


@pytest.mark.parametrize("settings", [{}, {"relief_obs": True, "action_prior": "goal"}, {"height_scan_obs": True}], ids=["paper", "relief_prior", "height_scan"])
def test_live_policy_from_checkpoint(terrain, tmp_path, settings):
    """A checkpoint's actor is rebuilt (weights_only load) from the run's settings and acts like the
    network it was saved from (incl. its observation statistics, the relief input and the action prior); a
    height-scan policy switches the env's height-scan group on (the env was made without it)."""
    import torch

    from vwarp.encoders.swae import SWAEEncoder
    from vwarp.learn.checkpoint import save_checkpoint
    from vwarp.learn.policy import VertiSelectorModel
    from vwarp.train import TrainSettings, obs_groups
    from vwarp.viewer.sources import load_policy, make_env

    torch.manual_seed(0)
    env = make_env("v4w", terrain, 2, 3, encoder=SWAEEncoder().eval())
    obs = env.get_observations()
    assert "height_scan" not in obs.keys()
    if settings.get("height_scan_obs"):
        from vwarp.env.height_scan import height_scan

        obs["height_scan"] = height_scan(env.patches.out_torch, 0.5 * env.relief)
    s = TrainSettings(preset="v4w", **settings)
    dist = {"class_name": "GaussianDistribution", "init_std": s.init_std}
    net = VertiSelectorModel(obs, obs_groups(s), "actor", 2, obs_normalization=True, distribution_cfg=dict(dist), action_prior=s.action_prior)
    n = net.obs_normalizer
    n._mean.normal_()
    n._std.uniform_(0.5, 2.0)
    ck = save_checkpoint(tmp_path / "model_3.pt", {"actor_state_dict": net.state_dict(), "meta": {"preset": "v4w"}, "iter": 3})
    act = load_policy(ck, env, {"settings": dict(preset="v4w", **settings)})
    with torch.inference_mode():
        np.testing.assert_allclose(act(env.get_observations(), env).numpy(), net(obs).numpy(), atol=1e-6)
        if settings.get("height_scan_obs"):  # an env made later (the live mode's, of another size) gets the group too
            other = make_env("v4w", terrain, 2, 3, encoder=env.encoder)
            np.testing.assert_allclose(act(other.get_observations(), other).numpy(), net(obs).numpy(), atol=1e-6)
    if settings:  # the paper's actor cannot read this checkpoint: a clear error, not a wrong policy
        with pytest.raises(ValueError, match="does not match"):
            load_policy(ck, env)
    bare = make_env("v4w", terrain, 2, 3, encoder=False)
    with pytest.raises(ValueError, match="SWAE"):
        load_policy(ck, bare)


# ---------------------------------------------------------------------- CLI
def test_cli_requires_a_source(capsys):
    from vwarp.view import main

    assert main([]) == 2
    assert "--demo" in capsys.readouterr().err
    assert main(["--rollout", "/nonexistent/ro.npz"]) == 2


def test_cli_refuses_bad_input_before_building(tmp_path, capsys):
    from vwarp.view import main

    afile = tmp_path / "afile"
    afile.write_text("mine")
    for args, says in ((["--demo", "--preset", "tank"], "unknown preset 'tank'"), (["--demo", "--terrain", "test"], "--demo generates its own"),
                       (["--demo", "--save-rollout", str(afile / "x.npz")], "is a file, not a directory"),
                       (["--demo", "--save-rollout", str(tmp_path)], "is a directory"), (["--demo", "--out-dir", str(afile)], "is a file"),
                       # an address of no interface here (TEST-NET-1, never assigned): viser would try port after port for ever
                       (["--demo", "--host", "192.0.2.1"], "--host 192.0.2.1: cannot listen there")):
        assert main(args) == 2
        assert says in capsys.readouterr().err
    assert afile.read_text() == "mine"


def test_cli_demo_builds_a_viewer_on_localhost(monkeypatch):
    from vwarp import view
    from vwarp.viewer import sources

    small = {}

    def demo_terrain(preset="v4w", seed=0, num_levels=20, device="cpu"):
        from vwarp.terrain import TerrainSet, flat_like, rock_testbed

        rugged = rock_testbed(preset, seed=seed, nx=64, ny=28, num_rocks=40)
        small["t"] = TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=num_levels, device=device)
        return small["t"]

    monkeypatch.setattr(sources, "demo_terrain", demo_terrain)
    args = view.parse_args(["--demo", "--port", "0", "--episodes", "2", "--steps", "8"])
    assert args.host == "127.0.0.1"
    a = view.build_app(args)
    try:
        assert a.server.get_host() == "127.0.0.1"
        assert a.rollout is not None and a.rollout.num_episodes == 2 and a.rollout.num_steps == 8
        lv = int(round(0.6 * 19))
        assert a.level == lv and np.all(a.rollout.level == lv)
        assert "straight-to-goal" in a.controllers
        with urllib.request.urlopen(a.url, timeout=10) as r:
            assert r.status == 200
    finally:
        a.stop()


def test_cli_demo_on_a_map_file(tmp_path, capsys):
    """--demo --terrain FILE: straight-to-goal recorded on the file's map (the last of 100 levels from flat ground),
    the map options reach load_map; map options with a named terrain, or a file without a driver, are refused."""
    from vwarp import view
    from vwarp.terrain import load_map, rock_testbed, save_map

    rugged = rock_testbed("v4w", seed=3, nx=64, ny=28, num_rocks=40)
    path = tmp_path / "drawn.png"
    z_range = save_map(rugged, path, layout="north-up")
    a = view.build_app(view.parse_args(["--demo", "--terrain", str(path), "--extent", f"{rugged.size_x},{rugged.size_y}", "--z-range", f"{z_range[0]},{z_range[1]}",
                                        "--map-layout", "north-up", "--port", "0", "--episodes", "2", "--steps", "4"]))
    try:
        ref = load_map(path, (rugged.size_x, rugged.size_y), z_range=z_range, layout="north-up").heights
        np.testing.assert_array_equal(a.terrain.rugged_map.heights, ref - ref.min())
        np.testing.assert_allclose(a.terrain.rugged_map.heights, rugged.heights - rugged.heights.min(), atol=(z_range[1] - z_range[0]) / 65535)
        assert a.terrain.num_levels == 100 and a.rollout.num_steps == 4 and np.all(a.rollout.level == 99)
    finally:
        a.stop()
    capsys.readouterr()
    for args, says in ((["--demo", "--extent", "1,1"], "--extent describe an elevation-map file"),
                       (["--rollout", str(path), "--terrain", str(path)], "a --rollout brings its own terrain"),
                       (["--demo", "--terrain", str(tmp_path / "none.tif")], "neither a named terrain")):
        assert view.main(args) == 2
        assert says in capsys.readouterr().err
    assert view.main(["--demo", "--terrain", str(path), "--z-range", "0,1", "--port", "0"]) == 2  # an image needs its extent
    assert "extent=(size_x, size_y) in metres is required" in capsys.readouterr().err


def test_cli_run_directory(monkeypatch, tmp_path, capsys, terrain):
    """--run: the run's preset and curriculum heatmap; its latest checkpoint's policy when it loads."""
    import json

    import torch

    import vwarp.terrain
    from vwarp import view
    from vwarp.learn.checkpoint import save_checkpoint
    from vwarp.learn.policy import VertiSelectorModel
    from vwarp.viewer.sources import make_env

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    dist = {"class_name": "GaussianDistribution", "init_std": 0.8}
    (run / "config.json").write_text(json.dumps({"settings": {"preset": "v4w", "sampler": "vs"}, "rsl_rl": {"actor": {"distribution_cfg": dist}}}))
    _metrics_csv(run / "metrics.csv", levels=terrain.num_levels, evals=4)
    env = make_env("v4w", terrain, 2, 3)
    net = VertiSelectorModel(env.get_observations(), {"actor": ["policy"], "critic": ["policy"]}, "actor", 2, distribution_cfg=dict(dist))
    for it in (9, 19):
        save_checkpoint(run / "checkpoints" / f"model_{it}.pt", {"actor_state_dict": net.state_dict(), "meta": {"preset": "v4w"}, "iter": it})
    monkeypatch.setattr(vwarp.terrain, "named_terrain", lambda name="train", preset="v4w", device=None, **kw: terrain)
    args = view.parse_args(["--run", str(run), "--port", "0", "--episodes", "2", "--steps", "5", "--level", "4"])
    a = view.build_app(args)
    try:
        out = capsys.readouterr().out
        assert a.metrics is not None and a.metrics["q"].shape == (4, terrain.num_levels)
        assert a.curriculum_image is not None
        assert a.level == 4
        if "policy" in a.controllers:  # the shipped SWAE weights are there
            assert a.rollout is not None and a.rollout.method == "policy" and a.rollout.num_steps == 5
        else:
            assert "cannot load the run's policy" in out and "model_19.pt" in out
    finally:
        a.stop()


# ---------------------------------------------------------------------- real browser
def _spread(img: np.ndarray) -> tuple[int, float, float]:
    """Distinct colours (5 bits per channel), std of the pixel values, share of non-white pixels."""
    q = (img[..., :3] >> 3).reshape(-1, 3)
    distinct = len(np.unique(q, axis=0))
    non_white = float(np.mean(np.any(img[..., :3] < 235, axis=-1)))
    return distinct, float(img[..., :3].std()), non_white


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed (CI installs it: apt-get install chromium)")
def test_headless_chromium_renders_the_terrain(rollout, tmp_path):
    from PIL import Image
    from playwright.sync_api import sync_playwright

    a = ViewerApp(port=0, rollouts=rollout, plots=False)
    profile = tempfile.mkdtemp(prefix="vwarp-chromium-")
    shots = {}
    try:
        # only the terrain: vehicles, goals and trails hidden
        for ep in a.episodes:
            ep.group.visible = False
        t_start = time.time()
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile,
                executable_path=CHROMIUM,
                headless=True,
                args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-dev-shm-usage"],
                viewport={"width": 1100, "height": 700},
            )
            print(f"browser up after {time.time() - t_start:.1f} s")
            page = ctx.new_page()
            page.goto(a.url, wait_until="load", timeout=60_000)
            page.wait_for_selector("canvas", timeout=60_000)
            print(f"canvas after {time.time() - t_start:.1f} s")

            def shoot(name, ok, timeout=60.0):
                t0 = time.time()
                while True:
                    path = tmp_path / f"{name}.png"
                    page.screenshot(path=str(path))
                    img = np.asarray(Image.open(path).convert("RGB"))[:, : int(0.62 * 1100)]  # left of the GUI panel
                    if ok(img) or time.time() - t0 > timeout:
                        print(f"{name}: {time.time() - t0:.1f} s")
                        shots[name] = (path, img)
                        return img
                    time.sleep(0.5)

            # wait until the client is connected and the scene has rendered
            terrain_img = shoot("terrain", lambda im: _spread(im)[0] > 150 and _spread(im)[2] > 0.08)
            a.terrain_node.visible = False
            empty_img = shoot("no_terrain", lambda im: np.mean(np.any(np.abs(im.astype(int) - terrain_img.astype(int)) > 30, axis=-1)) > 0.05, timeout=30.0)
            a.terrain_node.visible = True
            for ep in a.episodes:
                ep.group.visible = True
            a.set_frame(20)
            shoot("scene", lambda im: False, timeout=2.0)
            ctx.close()
        distinct, std, non_white = _spread(terrain_img)
        out = Path(os.environ.get("VWARP_SCREENSHOT_DIR", tmp_path))
        out.mkdir(parents=True, exist_ok=True)
        for name, (path, _) in shots.items():
            if out != tmp_path:
                shutil.copy(path, out / path.name)
        print(f"terrain screenshot: {distinct} distinct colours, std {std:.1f}, {100 * non_white:.0f} % non-white; saved under {out}")
        assert distinct > 150, f"only {distinct} distinct colours: the terrain did not render (see {shots['terrain'][0]})"
        assert std > 15.0, f"pixel std {std:.1f}: a blank page (see {shots['terrain'][0]})"
        assert non_white > 0.08, f"only {100 * non_white:.1f} % of the view is not background"
        # hiding the terrain node changes a large part of the picture: what we saw was the terrain
        changed = np.mean(np.any(np.abs(empty_img.astype(int) - terrain_img.astype(int)) > 30, axis=-1))
        assert changed > 0.05, f"hiding /terrain changed only {100 * changed:.1f} % of the pixels"
    finally:
        a.stop()
        shutil.rmtree(profile, ignore_errors=True)


def test_cli_level_with_a_rollout_file_alone_must_be_its_level(rollout, tmp_path):
    """--rollout FILE only shows the file: a --level it was not recorded on is refused, not silently ignored."""
    from vwarp import view

    path = rollout.save(tmp_path / "ro.npz")
    with pytest.raises(ValueError, match=r"--level 999: .* recorded on level 3 \(of 10\)"):
        view.build_app(view.parse_args(["--rollout", str(path), "--level", "999", "--port", "0"]))
    other = "hmmwv" if rollout.preset == "v4w" else "v4w"  # nor is another vehicle than the one recorded
    with pytest.raises(ValueError, match=rf"--preset {other} differs from the {rollout.preset} preset of --rollout"):
        view.build_app(view.parse_args(["--rollout", str(path), "--preset", other, "--port", "0"]))
    args = view.parse_args(["--rollout", str(path), "--level", "3", "--port", "0"])
    a = view.build_app(args)
    try:
        assert a.rollout is not None and np.all(a.rollout.level == 3)
    finally:
        a.stop()


def test_each_rollout_is_drawn_on_its_own_terrain(rollout, tmp_path):
    """A second rollout recorded on another terrain (and a rollout shown beside a viewer terrain) is drawn on the
    terrain it was recorded on, not on the first one's (before: 0.31 m off, a rock's height on the v4w course)."""
    from vwarp.env.nav_env import TerrainNavEnv
    from vwarp.terrain import TerrainSet, flat_like, rock_testbed
    from vwarp.train import straight_to_goal

    rugged = rock_testbed("v4w", seed=11, nx=96, ny=41, num_rocks=80)
    other = TerrainSet.from_maps(flat_like(rugged), rugged, num_levels=10, device="cpu")
    env = TerrainNavEnv(2, preset="v4w", terrain=other, device="cpu", encoder=False, fixed_level=6, seed=5)
    second = record_rollout(env, straight_to_goal, steps=5)
    a = ViewerApp(port=0, terrain=other, rollouts=[("first", rollout), ("second", second)], plots=False, out_dir=tmp_path)
    try:
        a.show_rollout(0)
        lv = int(rollout.level[0])
        np.testing.assert_allclose(a.level_heights(lv), rollout.level_heights(lv), atol=1e-5)
        a.show_rollout(1)
        np.testing.assert_allclose(a.level_heights(6), other.level_map(6).heights, atol=1e-5)
        assert np.abs(second.level_heights(6) - rollout.level_heights(6)).max() > 0.05  # the two terrains differ
    finally:
        a.stop()


def test_a_failed_start_frees_the_port(rollout, tmp_path):
    """A viewer whose constructor fails (here: a level outside the terrain) stops its server and threads."""
    import threading

    port = _free_port()
    before = {t.name for t in threading.enumerate()}
    with pytest.raises(ValueError, match="outside"):
        ViewerApp(port=port, rollouts=[("ro", rollout)], level=99, plots=True, out_dir=tmp_path)
    deadline = time.time() + 5.0
    while not _port_free(port) and time.time() < deadline:
        time.sleep(0.1)
    assert _port_free(port)
    time.sleep(0.2)
    assert not {"vwarp-playback", "vwarp-plots"} & ({t.name for t in threading.enumerate() if t.is_alive()} - before)


def test_slider_on_a_level_the_rollout_has_no_map_of(rollout, tmp_path):
    """A rollout with its level maps only (no base maps): the slider going to a level it has no map of leaves the
    viewer on the level it showed and says why (before: the slider and ``app.level`` moved, the terrain did not)."""
    import dataclasses

    bare = dataclasses.replace(rollout, base_flat=None, base_rugged=None)
    a = ViewerApp(port=0, rollouts=[("bare", bare)], plots=False, out_dir=tmp_path)
    try:
        shown = int(bare.level[0])
        other = (shown + 1) % int(bare.num_levels)
        a.gui_level.value = other  # as the browser would
        assert a.level == shown and a.gui_level.value == shown
        assert "not stored" in a.gui_terrain_info.content
    finally:
        a.stop()


def test_live_mode_on_the_shown_rollouts_terrain(rollout):
    """A viewer given rollouts only (``python -m vwarp.view --rollout FILE``) runs live on the shown rollout's terrain,
    rebuilt from its base maps (failed after the per-rollout terrains: no terrain while the live run was on screen)."""
    a = ViewerApp(port=0, rollouts=[("ro", rollout)], plots=False)
    try:
        t = a.start_live("straight-to-goal", level=int(rollout.level[0]), num_envs=2, steps=8, realtime=False)
        t.join(timeout=120)
        assert a.live_status.startswith("done"), a.live_status
        assert len(a.rollouts) == 2 and a.rollout is a.rollouts[1][1]
        np.testing.assert_allclose(a.rollout.base_rugged, rollout.base_rugged)
    finally:
        a.stop()


def test_the_live_mode_reuses_a_given_env(terrain):
    """An env handed to the viewer (as the command line does with the policy's env: its seed, device and encoder) is the
    one the live mode runs (before: the key it was stored under was never looked up, and a default env was built)."""
    from vwarp.env.nav_env import TerrainNavEnv

    env = TerrainNavEnv(2, preset="v4w", terrain=terrain, device="cpu", encoder=False, fixed_level=2, seed=7)
    a = ViewerApp(port=0, terrain=terrain, preset="v4w", level=2, plots=False)
    try:
        a.add_live_env(env, needs_encoder=False)
        assert a._live_env(2, 2, False) is env
    finally:
        a.stop()
