"""SWAE of the terrain patch (vwarp.encoders.swae): shapes, the sliced Wasserstein term, a short training
run on Warp-sampled patches, and the shipped fp16 encoder weights."""

import numpy as np
import pytest
import torch
import warp as wp

from vwarp.encoders.swae import (
    fused_for_inference,
    SWAE,
    SWAEDecoder,
    SWAEEncoder,
    TrainConfig,
    encode,
    load_encoder,
    load_pretrained,
    make_patches,
    save_encoder,
    sliced_wasserstein,
    train_swae,
    weights_path,
)
from vwarp.env.patch import PATCH_SIZE, random_patches
from vwarp.terrain import named_terrain

PRESETS = ("v4w", "hmmwv")


def test_shapes():
    torch.manual_seed(0)
    enc, dec = SWAEEncoder(), SWAEDecoder()
    x = torch.rand(3, 1, 64, 64) * 2 - 1
    assert enc.conv(x).shape == (3, 512, 2, 2)
    assert enc.fc.in_features == 2048 and enc.fc.out_features == 64
    convs = [m for m in enc.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128, 256, 512]
    assert all(c.kernel_size == (3, 3) and c.stride == (2, 2) and c.padding == (1, 1) for c in convs)
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules()) == 5
    z = enc(x)
    assert z.shape == (3, 64)
    tconvs = [m for m in dec.modules() if isinstance(m, torch.nn.ConvTranspose2d)]
    assert [c.in_channels for c in tconvs] == [512, 256, 128, 64, 32] and len(tconvs) == 5
    r = dec(z)
    assert r.shape == (3, 1, 64, 64) and r.abs().max() <= 1.0
    r2, z2 = SWAE()(x)
    assert r2.shape == (3, 1, 64, 64) and z2.shape == (3, 64)


def test_sliced_wasserstein():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(512, 64, generator=g)
    assert sliced_wasserstein(a, a.clone(), generator=g).item() == pytest.approx(0.0, abs=1e-10)
    near = sliced_wasserstein(a, generator=g).item()  # two N(0, I) samples: only the finite-sample floor
    shifted = sliced_wasserstein(a + 1.0, generator=g).item()  # mean shift of |1| per dim: ~ 64 / 64 = 1 per direction
    shrunk = sliced_wasserstein(0.01 * a, generator=g).item()  # collapsed latents: ~E[x^2] = 1
    assert near < 0.05 and 0.5 < shifted < 2.0 and 0.8 < shrunk < 1.2
    z = (0.1 * a).requires_grad_()
    sliced_wasserstein(z, generator=g, num_projections=50).backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


@pytest.fixture(scope="module")
def short_run():
    """A short CPU run: 1536 v4w patches, 1 epoch of batch 32 (48 Adam steps, ~10 s on 2 idle cores)."""
    wp.init()
    tr = make_patches("v4w", 1536, seed=100)
    ho = make_patches("v4w", 512, seed=101)
    cfg = TrainConfig(preset="v4w", epochs=1, batch=32, lr=3e-3, lam=1.0, num_projections=200, seed=1, progress=False)
    model, hist = train_swae(cfg, tr, ho, log=None)
    return model, hist, ho


def test_short_training_reconstructs(short_run):
    model, hist, ho = short_run
    base = hist["baselines"]["pixel_mean"]
    final = hist["final"]["heldout_recon"]
    # Minmax patches span [-1, 1] each: ignoring the input (per-pixel mean, the best such predictor for
    # MSE) costs ~0.7 of MSE + L1. An autoencoder that does not use its input cannot beat it; one that
    # encodes the large rocks' layout gets below half of it within a few dozen steps (this run: ~0.31).
    assert hist["init"]["recon"] > 0.9 * base
    assert final < 0.6 * base, (final, base)
    steps = np.array(hist["steps"])
    assert len(steps) == 48 and steps[-8:, 1].mean() < 0.6 * steps[:4, 1].mean()
    # reconstructions follow the input: higher correlation with their own patch than with another one
    model.eval()
    with torch.no_grad():
        r, _ = model(ho[:64])
    own = torch.nn.functional.cosine_similarity(r.flatten(1), ho[:64].flatten(1)).mean()
    other = torch.nn.functional.cosine_similarity(r.flatten(1), ho[:64].roll(1, 0).flatten(1)).mean()
    assert own > other + 0.3, (own, other)


def test_short_training_swd_falls(short_run):
    _, hist, _ = short_run
    # A fresh encoder's latents are almost constant (std ~1e-3), so their SW_2^2 to N(0, I) is ~1; training
    # with lam = 1 pulls them towards the prior.
    assert hist["init"]["swd"] > 0.8
    assert hist["final"]["heldout_swd"] < 0.5 * hist["init"]["swd"]
    steps = np.array(hist["steps"])
    assert steps[-8:, 2].mean() < 0.5 * steps[:4, 2].mean()


def test_save_load_roundtrip(short_run, tmp_path):
    model, _, ho = short_run
    enc = model.encoder.eval()
    p = tmp_path / "enc.pt"
    meta = save_encoder(enc, p, {"preset": "v4w", "patch_size": 1.28, "normalisation": "minmax"})
    blob = torch.load(p, weights_only=True)
    assert all(v.dtype == torch.float16 for v in blob["state"].values() if v.is_floating_point())
    assert not any(k.startswith("decoder") for k in blob["state"])
    e2 = load_encoder(p)
    assert not e2.training and not any(q.requires_grad for q in e2.parameters())
    assert e2.meta["id"] == meta["id"] and len(meta["id"]) == 12
    z1, z2 = encode(enc, ho[:128]), encode(e2, ho[:128])
    assert (z1 - z2).abs().max() < 0.05 * z1.abs().max()


def test_encode_helper(short_run):
    model, _, ho = short_run
    enc = model.encoder.eval()
    z = encode(enc, ho[:100])
    assert z.shape == (100, 64) and z.dtype == torch.float32
    assert torch.allclose(encode(enc, ho[:100], batch_size=32), z, atol=1e-5)
    assert torch.allclose(encode(enc, ho[:100], channels_last=True), z, atol=1e-4)
    assert torch.allclose(encode(enc, ho[:100].numpy()), z, atol=1e-6)
    zb = encode(enc, ho[:100], bf16=True)
    assert torch.isfinite(zb).all() and (zb - z).abs().mean() < 0.1 * z.abs().mean()
    w = wp.from_torch(ho[:100].contiguous())
    assert torch.allclose(encode(enc, w), z, atol=1e-6)


@pytest.mark.parametrize("preset", PRESETS)
def test_shipped_weights(preset):
    path = weights_path(preset)
    assert path.exists(), f"shipped weights missing: {path}"
    assert path.stat().st_size < 10e6
    enc = load_pretrained(preset, "cpu")
    m = enc.meta
    assert m["preset"] == preset and m["patch_size"] == pytest.approx(PATCH_SIZE[preset])
    assert m["normalisation"] == "minmax" and m["pixels"] == 64 and m["latent_dim"] == 64
    assert not enc.training and not any(q.requires_grad for q in enc.parameters())
    # the shipped metadata records a trained model: held-out recon well below the input-blind baseline
    assert m["heldout_recon"] < 0.5 * m["baseline_pixel_mean_recon"]
    wp.init()
    ts = named_terrain("train", preset, device="cpu")
    p = random_patches(ts, 256, size=m["patch_size"], seed=999)
    z = encode(enc, p)
    assert z.shape == (256, 64) and torch.isfinite(z).all()
    # informative, roughly prior-scaled latents: spread across patches, not collapsed or exploding
    s = z.std(0)
    assert 0.2 < s.mean() < 3.0 and z.mean(0).abs().mean() < 1.0
    assert sliced_wasserstein(z, generator=torch.Generator().manual_seed(0), num_projections=500) < 0.5


def test_plot_reconstructions_leaves_the_matplotlib_backend_alone(tmp_path):
    import matplotlib
    import torch

    from vwarp.encoders.swae import SWAE, plot_reconstructions

    original = matplotlib.get_backend()
    matplotlib.use("svg")  # a backend other than Agg, as a notebook's inline one would be
    try:
        torch.manual_seed(0)
        out = plot_reconstructions(SWAE(), torch.rand(3, 1, 64, 64) * 2 - 1, tmp_path / "r.png", num=3)
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(original)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000


def test_bf16_latents_of_shipped_encoder_match_fp32():
    """The bf16 default (encoder precision "auto" where bf16 is native) changes the shipped encoder's
    latents of real terrain patches by well under 1 % RMS."""
    ts = named_terrain("train", "hmmwv", device="cpu")
    patches = random_patches(ts, 256, size="hmmwv", seed=5)
    enc = load_pretrained("hmmwv", "cpu")
    z = encode(enc, patches)
    zb = encode(enc, patches, bf16=True)
    rel_rms = float(((zb - z).pow(2).mean() / z.pow(2).mean()).sqrt())
    assert rel_rms < 0.01, rel_rms
    assert not torch.equal(z, zb)  # bf16 really ran


def test_fused_encoder_matches_the_original():
    """Folding BatchNorm into the convolutions (the env's inference copy) keeps the latents of real
    patches (fp32: to float rounding; bf16: no further from fp32 than the original's bf16), leaves the
    original untouched, and has no BatchNorm left."""
    ts = named_terrain("train", "hmmwv", device="cpu")
    patches = random_patches(ts, 128, size="hmmwv", seed=6)
    enc = load_pretrained("hmmwv", "cpu")
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    fused = fused_for_inference(enc)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    assert all(torch.equal(before[k], v) for k, v in enc.state_dict().items())
    assert fused.meta == enc.meta and not fused.training
    z = encode(enc, patches)
    zf = encode(fused, patches)
    rel = lambda a: float(((a - z).pow(2).mean() / z.pow(2).mean()).sqrt())
    assert rel(zf) < 1e-5, rel(zf)
    assert rel(encode(fused, patches, bf16=True)) < 1.5 * rel(encode(enc, patches, bf16=True))
    # a non-trivial BatchNorm: a fresh encoder with random running statistics
    torch.manual_seed(1)
    e2 = SWAEEncoder()
    for m in e2.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
    e2.train()
    f2 = fused_for_inference(e2)
    assert e2.training  # mode restored
    e2.eval()
    x = patches[:8]
    assert torch.allclose(encode(f2, x), encode(e2, x), rtol=1e-4, atol=1e-5)


def test_an_fp16_encoder_encodes():
    """``encode`` feeds an fp16 encoder fp16 patches (before: fp32 patches, a dtype error in the first convolution)."""
    import copy

    ts = named_terrain("train", "v4w", device="cpu")
    x = random_patches(ts, 8, size="v4w", seed=6)
    enc = load_pretrained("v4w", "cpu")
    ref = encode(enc, x)
    half = encode(copy.deepcopy(enc).half(), x)
    assert half.dtype == torch.float32
    assert float((half - ref).norm() / ref.norm()) < 0.01


def test_resolve_precision(monkeypatch):
    from vwarp.encoders import swae

    # CUDA: bf16 from compute capability 8.0 (Ampere) on; a V100 / T4 emulates it
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (9, 0))
    assert swae.resolve_precision("auto", "cuda:0") == "bf16"
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: (7, 5))
    assert swae.resolve_precision("auto", "cuda:0") == "fp32"
    assert swae.resolve_precision("fp32", "cuda:0") == "fp32"
    assert swae.resolve_precision("bf16", "cpu") == "bf16"
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    assert swae.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    assert swae.resolve_precision("auto", "cpu") == "bf16"
    with pytest.raises(ValueError, match="fp16"):
        swae.resolve_precision("fp16", "cpu")


def test_command_line_refuses_bad_input_before_training(tmp_path, capsys):
    from vwarp.encoders import swae

    out = tmp_path / "enc.pt"
    for flags, says in ((["--epochs", "0"], "--epochs must be a positive integer"), (["--batch", "64", "--patches", "32"], "exceeds --patches"),
                        (["--lr", "nan"], "--lr must be a positive number"), (["--device", "nonsense"], "is not a torch device")):
        assert swae.main(["--out", str(out)] + flags) == 2
        assert says in capsys.readouterr().err
    assert swae.main(["--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    out.write_bytes(b"mine")
    assert swae.main(["--out", str(out)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == b"mine"


def test_encoder_trained_on_a_map_file(tmp_path, capsys):
    """--train-map: the patches come from the map's levels (not the rock testbed), the encoder file records the map,
    and map flags without --train-map or a map smaller than a patch are refused."""
    from vwarp.encoders import swae
    from vwarp.terrain import MapFile, map_terrain, plane, save_map

    ramp = plane(3.0, 2.0, 151, 101, slope_x=0.2)  # a ramp: every patch is the same tilted plane, unlike the rocks
    save_map(ramp, tmp_path / "ramp.npy")
    record, m = MapFile.open(tmp_path / "ramp.npy", extent=(3.0, 2.0))
    got = swae.make_patches("v4w", 32, seed=3, train_map=record.to_dict())
    want = random_patches(map_terrain(m, device="cpu"), 32, size="v4w", seed=3)
    assert torch.equal(got, want)
    rocks = swae.make_patches("v4w", 32, seed=3, nx=80, ny=34)  # the named set (coarse grid for speed)
    assert not torch.allclose(got, rocks, atol=0.1)
    out = tmp_path / "ramp_swae.pt"
    assert swae.main(["--preset", "v4w", "--out", str(out), "--train-map", str(tmp_path / "ramp.npy"), "--extent", "3,2", "--patches", "64",
                      "--heldout", "16", "--epochs", "1", "--batch", "32", "--no-progress"]) == 0
    meta = swae.load_encoder(out, "cpu").meta
    assert meta["terrain"] == str((tmp_path / "ramp.npy").resolve()) and meta["train_map"]["sha256"] == record.sha256
    capsys.readouterr()
    assert swae.main(["--out", str(tmp_path / "x.pt"), "--extent", "3,2"]) == 2
    assert "describe the map file of --train-map" in capsys.readouterr().err
    assert swae.main(["--preset", "hmmwv", "--out", str(tmp_path / "y.pt"), "--train-map", str(tmp_path / "ramp.npy"), "--extent", "3,2"]) == 2
    assert "smaller than one 13.44 m patch" in capsys.readouterr().err
