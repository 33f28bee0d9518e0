"""Sliced-Wasserstein Autoencoder (SWAE, Kolouri et al. 2018) of the terrain patch, as in the paper.

Architecture (paper Sec. IV-A, "SWAE Architecture"; the original follows the PyTorch-VAE SWAE layout):

* :class:`SWAEEncoder`: five ``Conv2d(3x3, stride 2, padding 1) + BatchNorm2d + LeakyReLU`` blocks with
  32, 64, 128, 256, 512 channels take a ``(B, 1, 64, 64)`` patch to ``(B, 512, 2, 2)``; flatten (2048) and
  ``Linear(2048, 64)`` give the 64-d latent ``z``.
* :class:`SWAEDecoder`: ``Linear(64, 2048)`` -> ``(512, 2, 2)``, then five ``ConvTranspose2d(3x3, stride 2,
  padding 1, output_padding 1) + BatchNorm2d + LeakyReLU`` blocks with 256, 128, 64, 32, 32 channels
  (``2 -> 64`` pixels), a ``Conv2d(32, 1, 3x3)`` and ``Tanh``: a ``(B, 1, 64, 64)`` patch in ``[-1, 1]``.

Loss (:func:`swae_loss`): ``MSE + L1`` reconstruction (the original's) ``+ lam * SWD``, where SWD is the
sliced Wasserstein-2 distance (squared, :func:`sliced_wasserstein`) between the latent batch and as many
samples of the prior ``N(0, I)``, over ``num_projections`` random unit directions (default 200).

Training data are patches cut by the Warp kernel of :mod:`vwarp.env.patch` from the training levels
(``vwarp.terrain.named_terrain("train", preset)``) at random positions, headings and levels::

    python -m vwarp.encoders.swae --preset v4w --out my_swae_v4w.pt

or, beyond the paper, from the levels of your own elevation map (``--train-map FILE``, with the map-file options of
:func:`vwarp.terrain.load_map`; levels as :func:`vwarp.terrain.map_terrain`), and
``python -m vwarp.train --encoder my_swae_v4w.pt`` trains a policy on it (evaluate and view load the file the
run names). The shipped weights were made so, with ``--out vwarp/encoders/weights/swae_v4w.pt --overwrite``; every
run without ``--encoder`` loads them, and checkpoints name the encoder they were trained with.

The shipped weights (``weights/swae_{preset}.pt``) hold the *encoder only*, in fp16, with metadata; load a
frozen encoder with :func:`load_pretrained` and run it with :func:`encode`.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import io
import math
import pickle
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

#: Latent size of the paper.
LATENT_DIM = 64
#: Encoder channels of the paper (the decoder mirrors them).
CHANNELS = (32, 64, 128, 256, 512)
#: Side of the input patch in pixels.
PIXELS = 64
#: Folder of the shipped weights.
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: Format tag of the weight files written by :func:`save_encoder`.
FORMAT = "vwarp-swae-encoder/1"


def _conv_block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.BatchNorm2d(cout), nn.LeakyReLU())


def _deconv_block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1), nn.BatchNorm2d(cout), nn.LeakyReLU())


class SWAEEncoder(nn.Module):
    """Patch ``(B, 1, 64, 64)`` (normalised heights, dimensionless) -> latent ``(B, latent_dim)``.

    Attributes:
        meta: metadata of loaded weights (preset, patch size in m, normalisation, id, ...); ``{}`` if fresh.
    """

    def __init__(self, latent_dim: int = LATENT_DIM, channels=CHANNELS, pixels: int = PIXELS):
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if pixels % (2 ** len(channels)):
            raise ValueError(f"pixels ({pixels}) must be divisible by 2^{len(channels)}")
        self.latent_dim = int(latent_dim)
        self.channels = channels
        self.pixels = int(pixels)
        self.feature_side = self.pixels // 2 ** len(channels)
        blocks, cin = [], 1
        for c in channels:
            blocks.append(_conv_block(cin, c))
            cin = c
        self.conv = nn.Sequential(*blocks)
        self.fc = nn.Linear(channels[-1] * self.feature_side**2, self.latent_dim)
        self.meta: dict = {}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, 1, pixels, pixels)`` -> ``z``: ``(B, latent_dim)``."""
        return self.fc(torch.flatten(self.conv(x), 1))


class SWAEDecoder(nn.Module):
    """Latent ``(B, latent_dim)`` -> reconstructed patch ``(B, 1, 64, 64)`` in ``[-1, 1]`` (Tanh)."""

    def __init__(self, latent_dim: int = LATENT_DIM, channels=CHANNELS, pixels: int = PIXELS):
        super().__init__()
        rev = tuple(int(c) for c in channels)[::-1]
        self.side = int(pixels) // 2 ** len(rev)
        self.rev = rev
        self.fc = nn.Linear(int(latent_dim), rev[0] * self.side**2)
        outs = list(rev[1:]) + [rev[-1]]
        blocks, cin = [], rev[0]
        for c in outs:
            blocks.append(_deconv_block(cin, c))
            cin = c
        self.deconv = nn.Sequential(*blocks)
        self.head = nn.Sequential(nn.Conv2d(cin, 1, 3, padding=1), nn.Tanh())

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """``z``: ``(B, latent_dim)`` -> ``(B, 1, pixels, pixels)``."""
        h = self.fc(z).view(-1, self.rev[0], self.side, self.side)
        return self.head(self.deconv(h))


class SWAE(nn.Module):
    """Encoder + decoder; ``forward(x)`` returns ``(reconstruction (B,1,64,64), z (B,64))``."""

    def __init__(self, latent_dim: int = LATENT_DIM, channels=CHANNELS, pixels: int = PIXELS):
        super().__init__()
        self.encoder = SWAEEncoder(latent_dim, channels, pixels)
        self.decoder = SWAEDecoder(latent_dim, channels, pixels)

    def forward(self, x: torch.Tensor):
        z = self.encoder(x)
        return self.decoder(z), z


def sliced_wasserstein(z: torch.Tensor, prior: torch.Tensor | None = None, num_projections: int = 200, p: float = 2.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """Sliced Wasserstein distance ``SW_p^p`` between the rows of ``z`` and prior samples (scalar tensor).

    Both sample sets ``(N, D)`` are projected on ``num_projections`` directions drawn uniformly on the unit
    sphere; per direction the sorted projections are matched (the 1-D optimal transport) and
    ``|a - b|^p`` is averaged over samples and directions. ``prior=None`` draws ``N`` samples of ``N(0, I)``.
    ``generator`` (on ``z``'s device) makes the draws reproducible. Differentiable in ``z``.
    """
    if z.ndim != 2:
        raise ValueError(f"z must be (N, D), got shape {tuple(z.shape)}")
    n, d = z.shape
    if prior is None:
        prior = torch.randn(n, d, device=z.device, dtype=z.dtype, generator=generator)
    elif prior.shape != z.shape:
        raise ValueError(f"prior shape {tuple(prior.shape)} differs from z shape {tuple(z.shape)}")
    proj = torch.randn(d, int(num_projections), device=z.device, dtype=z.dtype, generator=generator)
    proj = proj / proj.norm(dim=0, keepdim=True)
    a = torch.sort(z @ proj, dim=0).values
    b = torch.sort(prior.to(z.dtype) @ proj, dim=0).values
    return (a - b).abs().pow(p).mean()


def swae_loss(x: torch.Tensor, recon: torch.Tensor, z: torch.Tensor, lam: float = 1.0, num_projections: int = 200, generator=None) -> dict:
    """The SWAE objective: ``loss = MSE + L1 + lam * SWD(z, N(0, I))``; returns all four terms and ``recon = MSE + L1``."""
    mse = F.mse_loss(recon, x)
    l1 = F.l1_loss(recon, x)
    swd = sliced_wasserstein(z, num_projections=num_projections, generator=generator)
    rec = mse + l1
    return {"loss": rec + lam * swd, "recon": rec, "mse": mse, "l1": l1, "swd": swd}


# ----------------------------------------------------------------------------------------------------------
# Inference helpers
# ----------------------------------------------------------------------------------------------------------


def _to_torch(patches) -> torch.Tensor:
    if isinstance(patches, torch.Tensor):
        return patches
    try:
        import warp as wp

        if isinstance(patches, wp.array):
            wp.synchronize_device(patches.device)
            return wp.to_torch(patches)
    except ImportError:  # pragma: no cover
        pass
    return torch.as_tensor(np.asarray(patches), dtype=torch.float32)


def native_bf16(device: str) -> bool:
    """True where bf16 encoder inference is both fast and accurate enough to be the default on ``device``:
    CUDA devices of compute capability 8.0 or newer (bf16 tensor cores), and CPUs with native bf16 matrix units
    (AVX512-BF16 or AMX), where autocast runs the SWAE 2.7x faster than fp32 (128 envs on 2 cores: 0.63 s vs 1.70 s
    of encoder time per training iteration, RESULTS.md) with latents within 0.25-0.35 % relative RMS of fp32 (max abs
    error 0.014-0.021 at latent std ~0.9; folded, channels-last). Older GPUs and other CPUs emulate bf16."""
    if str(device).startswith("cuda"):
        if not torch.cuda.is_available():
            return False
        return torch.cuda.get_device_capability(torch.device(device))[0] >= 8
    probe = getattr(torch.cpu, "_is_avx512_bf16_supported", None), getattr(torch.cpu, "_is_amx_tile_supported", None)
    return any(bool(f()) for f in probe if f is not None)


def resolve_precision(precision: str, device: str) -> str:
    """``"fp32"`` or ``"bf16"`` for a requested encoder ``precision`` (``"auto"``, ``"fp32"`` or ``"bf16"``):
    ``"auto"`` is bf16 where :func:`native_bf16` holds, else fp32."""
    if precision not in ("auto", "fp32", "bf16"):
        raise ValueError(f"encoder precision must be 'auto', 'fp32' or 'bf16', got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def fused_for_inference(encoder: SWAEEncoder) -> SWAEEncoder:
    """A frozen copy of ``encoder`` with each BatchNorm folded into its convolution (eval-mode statistics).

    Computes the same function as ``encoder`` in eval mode (fp32 latents agree to ~3e-7 relative RMS)
    with one memory pass less per block: each block becomes ``Conv2d -> LeakyReLU(inplace)``. Folding is
    torch's ``torch.nn.utils.fusion.fuse_conv_bn_eval``. The original is left unchanged; ``meta`` is shared.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    was_training = encoder.training
    encoder.eval()
    fused = copy.deepcopy(encoder)
    encoder.train(was_training)
    for block in fused.conv:
        conv, bn, act = block[0], block[1], block[2]
        if isinstance(bn, nn.BatchNorm2d):
            block[0], block[1] = fuse_conv_bn_eval(conv, bn), nn.Identity()
        if isinstance(act, nn.LeakyReLU):
            act.inplace = True
    fused.meta = encoder.meta
    return fused.eval().requires_grad_(False)


def encode(encoder: SWAEEncoder, patches, batch_size: int | None = None, bf16: bool = False, channels_last: bool = False) -> torch.Tensor:
    """Latents ``(B, latent_dim)`` float32 of patches ``(B, 1, 64, 64)`` (torch tensor, wp.array or numpy).

    Runs under ``torch.no_grad`` on the encoder's device (patches are moved there; the result stays there).
    ``batch_size`` splits large batches; ``bf16`` runs under CUDA/CPU autocast to bfloat16 (faster on GPUs
    with tensor cores, latents differ by ~1e-2); ``channels_last`` uses NHWC memory format (faster cuDNN
    convolutions). The encoder is used in whatever mode it is in (:func:`load_pretrained` gives eval mode).
    """
    x = _to_torch(patches)
    if x.ndim == 3:
        x = x.unsqueeze(1)
    if x.ndim != 4 or x.shape[1] != 1:
        raise ValueError(f"patches must be (B, 1, H, W), got shape {tuple(x.shape)}")
    param = next(encoder.parameters())
    x = x.to(device=param.device, dtype=param.dtype, non_blocking=True)  # fp32 patches for fp32 weights, fp16 for fp16
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    bs = x.shape[0] if not batch_size else int(batch_size)
    outs = []
    with torch.no_grad():
        for s in range(0, x.shape[0], max(bs, 1)):
            xb = x[s : s + bs]
            if bf16:
                with torch.autocast(device_type=param.device.type, dtype=torch.bfloat16):
                    outs.append(encoder(xb).float())
            else:
                outs.append(encoder(xb).float())
    if not outs:
        return torch.zeros((0, encoder.latent_dim), device=param.device)
    return torch.cat(outs, 0)


# ----------------------------------------------------------------------------------------------------------
# Weight files
# ----------------------------------------------------------------------------------------------------------


def weights_path(preset: str) -> Path:
    """Path of the shipped encoder weights of ``preset``: ``vwarp/encoders/weights/swae_{preset}.pt``."""
    return WEIGHTS_DIR / f"swae_{preset}.pt"


def _state_hash(state: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        h.update(state[k].cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


def _plain(v):
    """Metadata value as a plain Python type that ``torch.load(weights_only=True)`` accepts."""
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return str(v)


def save_encoder(encoder: SWAEEncoder, path, meta: dict | None = None) -> dict:
    """Write the encoder's parameters and BatchNorm statistics in fp16 plus metadata to ``path``.

    ``meta`` (str / int / float / bool / lists and dicts of them only, so the file loads with ``weights_only=True``)
    should carry ``preset``, ``patch_size`` (m), ``normalisation``; ``id`` (hash of the fp16 state),
    ``latent_dim``, ``channels``, ``pixels`` and ``format`` are added. Returns the stored metadata.
    """
    state = {}
    for k, v in encoder.state_dict().items():
        state[k] = v.detach().to("cpu", torch.float16) if v.is_floating_point() else v.detach().cpu()
    m = {str(k): _plain(v) for k, v in (meta or {}).items()}
    m.update(format=FORMAT, latent_dim=encoder.latent_dim, channels=list(encoder.channels), pixels=encoder.pixels, id=_state_hash(state))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({"state": state, "meta": m}, buf)
    path.write_bytes(buf.getvalue())
    return m


def load_encoder(path, device="cpu", frozen: bool = True) -> SWAEEncoder:
    """Load an encoder file of :func:`save_encoder` (``torch.load(weights_only=True)``) as float32 on ``device``.

    ``frozen``: eval mode (BatchNorm uses its running statistics) and ``requires_grad=False``.
    """
    blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    meta = blob["meta"]
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path} is not a vwarp SWAE encoder file (format {meta.get('format')!r})")
    enc = SWAEEncoder(meta["latent_dim"], meta["channels"], meta["pixels"])
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in blob["state"].items()}
    enc.load_state_dict(state)
    enc.meta = dict(meta)
    enc = enc.to(device)
    if frozen:
        enc.eval()
        enc.requires_grad_(False)
    return enc


def load_pretrained(preset: str = "v4w", device="cpu") -> SWAEEncoder:
    """The shipped, frozen (eval mode, no grad) float32 encoder of ``preset`` (``"v4w"`` or ``"hmmwv"``) on ``device``.

    Its ``meta`` says which patches it expects: ``meta["patch_size"]`` (m), ``meta["normalisation"]``,
    ``meta["pixels"]``; feed it patches of :mod:`vwarp.env.patch` cut with those settings.
    """
    path = weights_path(preset)
    if not path.exists():
        raise FileNotFoundError(f"no shipped SWAE weights for preset {preset!r} at {path}; train them with `python -m vwarp.encoders.swae --preset {preset} --out {path}`")
    return load_encoder(path, device)


def policy_encoder(preset: str, path=None, device="cpu", normalisation: str = "minmax") -> SWAEEncoder:
    """The frozen encoder a policy sees the terrain through: the file ``path`` of :func:`save_encoder` (e.g.
    one trained with ``python -m vwarp.encoders.swae --out PATH``), or the preset's shipped one when None.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not an encoder file, or one trained for another preset, patch size or ``normalisation``
            (the env's, default the original's ``"minmax"``).
    """
    if path is None:
        return load_pretrained(preset, device)
    if not Path(path).is_file():
        raise FileNotFoundError(f"no SWAE encoder file at {path}")
    try:
        enc = load_encoder(path, device)
    except (KeyError, RuntimeError, TypeError, IndexError, AttributeError, pickle.UnpicklingError) as e:
        raise ValueError(f"{path} is not a vwarp SWAE encoder file ({type(e).__name__})") from None
    from ..env.patch import PATCH_SIZE

    if enc.meta.get("preset") not in (None, preset):
        raise ValueError(f"{path} is an encoder of preset {enc.meta['preset']!r}, not {preset!r}")
    err = patch_mismatch(enc, PATCH_SIZE[preset], normalisation)
    if err:
        raise ValueError(f"{path}: {err}")
    return enc


def patch_mismatch(encoder, patch_size: float, normalisation: str) -> str | None:
    """Why ``encoder`` cannot read an env's patches of side ``patch_size`` (m) cut with ``normalisation``
    (from its ``meta``), or None if it can (or its meta does not say)."""
    meta = getattr(encoder, "meta", {}) or {}
    if meta.get("normalisation") not in (None, normalisation):
        return f"the encoder was trained on {meta['normalisation']!r} patches, the env cuts {normalisation!r} patches"
    if "patch_size" in meta and abs(float(meta["patch_size"]) - float(patch_size)) > 1e-6:
        return f"the encoder was trained on {float(meta['patch_size']):g} m patches, the env cuts {float(patch_size):g} m patches"
    return None


def other_encoder(checkpoint: dict, encoder) -> tuple[str, str] | None:
    """``(trained with, given)`` SWAE ids when ``checkpoint`` (a vwarp training checkpoint) names another encoder
    than ``encoder``, else None (also when either id is unknown)."""
    want = (checkpoint.get("meta") or {}).get("swae_id")
    have = (getattr(encoder, "meta", {}) or {}).get("id")
    return (want, have) if want and have and want != have else None


# ----------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------


@dataclass
class TrainConfig:
    """Settings of :func:`train_swae` (defaults are those of the shipped weights).

    Attributes:
        preset: terrain / patch preset (``"v4w"`` or ``"hmmwv"``).
        patches: number of training patches (the original: 50,000).
        heldout: number of held-out patches (fresh random poses on the training levels).
        epochs, batch, lr: Adam training; the learning rate decays by a cosine to ``lr * 0.02``.
        lam: weight of the sliced Wasserstein term.
        num_projections: projections of the sliced Wasserstein term.
        normalisation: patch normalisation of :mod:`vwarp.env.patch` (the original: ``"minmax"``).
        patch_size: patch side in metres; ``None`` = ``PATCH_SIZE[preset]``.
        seed: seed of the patch poses, the weights' initialisation and the batches.
        device: torch device of the model (``"cpu"``, ``"cuda"``).
        warp_device: Warp device of the patch sampler; ``None`` = ``"cpu"`` for a CPU model, else ``"cuda:0"``.
        terrain: named terrain set of the training patches.
        train_map: a :class:`vwarp.terrain.MapFile` record (``to_dict()``): the training patches come from the levels
            of that map instead (``terrain`` is then ignored); ``None``: the named set.
        terrain_overrides: rock-testbed overrides passed to ``named_terrain`` (e.g. a coarser grid in tests).
        threads: torch CPU threads (``None`` leaves torch's default).
        channels_last: train in NHWC memory format (about 2.5x faster on CPU with oneDNN, also good on GPUs).
        progress: show a tqdm bar.
    """

    preset: str = "v4w"
    patches: int = 20000
    heldout: int = 1024
    epochs: int = 4
    batch: int = 64
    lr: float = 1e-3
    lam: float = 1.0
    num_projections: int = 200
    normalisation: str = "minmax"
    patch_size: float | None = None
    seed: int = 0
    device: str = "cpu"
    warp_device: str | None = None
    terrain: str = "train"
    train_map: dict | None = None
    terrain_overrides: dict = field(default_factory=dict)
    threads: int | None = None
    channels_last: bool = True
    progress: bool = True


def make_patches(preset: str, num: int, seed: int, normalisation: str = "minmax", patch_size=None, terrain: str = "train", warp_device="cpu", train_map: dict | None = None, **overrides) -> torch.Tensor:
    """``num`` random patches ``(num, 1, 64, 64)`` float32 from the levels of ``named_terrain(terrain, preset)``, or of
    the map file ``train_map`` (a :class:`vwarp.terrain.MapFile` record; :func:`vwarp.terrain.map_terrain`)."""
    import warp as wp

    from vwarp.env.patch import PATCH_SIZE, random_patches
    from vwarp.terrain import named_terrain, recorded_map_terrain

    wp.init()
    if train_map is not None:
        ts = recorded_map_terrain(train_map, device=warp_device)
    else:
        ts = named_terrain(terrain, preset, device=warp_device, **overrides)
    size = PATCH_SIZE[preset] if patch_size is None else float(patch_size)
    return random_patches(ts, int(num), size=size, normalisation=normalisation, seed=int(seed))


def evaluate(model: SWAE, patches: torch.Tensor, batch: int = 256, num_projections: int = 1000, seed: int = 0) -> dict:
    """Held-out metrics in eval mode: ``recon`` (MSE + L1), ``mse``, ``l1`` and ``swd`` of all latents to N(0, I).

    The SWD uses a fixed generator (``seed``) so values are comparable between calls; with ``N`` latents its
    floor (two independent N(0, I) samples) is about ``2 / N`` ... ``4 / N``, not 0.
    """
    was = model.training
    model.eval()
    dev = next(model.parameters()).device
    mse = l1 = 0.0
    zs = []
    with torch.no_grad():
        for s in range(0, patches.shape[0], batch):
            x = patches[s : s + batch].to(dev)
            r, z = model(x)
            mse += F.mse_loss(r, x, reduction="sum").item()
            l1 += F.l1_loss(r, x, reduction="sum").item()
            zs.append(z)
        z = torch.cat(zs)
        g = torch.Generator(device=dev).manual_seed(seed)
        swd = sliced_wasserstein(z, num_projections=num_projections, generator=g).item()
    model.train(was)
    n = patches.numel()
    return {"recon": (mse + l1) / n, "mse": mse / n, "l1": l1 / n, "swd": swd, "z_mean_abs": z.mean(0).abs().mean().item(), "z_std": z.std(0).mean().item()}


def baseline_losses(train: torch.Tensor, heldout: torch.Tensor) -> dict:
    """Reconstruction losses (MSE + L1) on ``heldout`` of predictions that ignore the input.

    ``pixel_mean``: every patch predicted as the per-pixel mean of ``train``; ``pixel_median``: the
    per-pixel median (the L1-optimal constant); ``constant``: the best single constant (the global mean).
    """
    out = {}
    for name, pred in (("pixel_mean", train.mean(0, keepdim=True)), ("pixel_median", train.median(0, keepdim=True).values), ("constant", train.mean().expand(1, 1, 1, 1))):
        p = pred.expand_as(heldout)
        out[name] = (F.mse_loss(p, heldout) + F.l1_loss(p, heldout)).item()
    return out


def train_swae(cfg: TrainConfig, train_patches: torch.Tensor | None = None, heldout_patches: torch.Tensor | None = None, log=print):
    """Train a SWAE on Warp-sampled patches; returns ``(model, history)``.

    ``history``: ``config``, ``baselines`` (:func:`baseline_losses`), ``init`` (held-out metrics before
    training), ``steps`` (per Adam step: ``[loss, recon, swd]`` of the training batch), ``epochs`` (per epoch: ``train_loss``, ``train_recon``, ``train_swd``, held-out metrics of
    :func:`evaluate`), ``final`` (the last held-out metrics) and ``seconds``. Patches can be passed in to
    reuse them; else ``cfg.patches`` and ``cfg.heldout`` are sampled (held-out with another RNG stream).
    """
    from tqdm.auto import tqdm

    t0 = time.time()
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    dev = torch.device(cfg.device)
    wdev = cfg.warp_device or ("cpu" if dev.type == "cpu" else f"cuda:{dev.index or 0}")
    if train_patches is None:
        train_patches = make_patches(cfg.preset, cfg.patches, 2 * cfg.seed, cfg.normalisation, cfg.patch_size, cfg.terrain, wdev, cfg.train_map, **cfg.terrain_overrides)
    if heldout_patches is None:
        heldout_patches = make_patches(cfg.preset, cfg.heldout, 2 * cfg.seed + 1, cfg.normalisation, cfg.patch_size, cfg.terrain, wdev, cfg.train_map, **cfg.terrain_overrides)
    fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format
    train_patches = train_patches.to(dev).contiguous(memory_format=fmt)
    heldout_patches = heldout_patches.to(dev).contiguous(memory_format=fmt)
    torch.manual_seed(cfg.seed)
    model = SWAE().to(dev).to(memory_format=fmt)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    n = train_patches.shape[0]
    steps_per_epoch = n // cfg.batch
    if steps_per_epoch < 1:
        raise ValueError(f"need at least one batch of {cfg.batch} patches, got {n}")
    total = steps_per_epoch * cfg.epochs
    warm = max(1, min(50, total // 20))

    def lr_at(step):
        if step < warm:
            return cfg.lr * (step + 1) / warm
        q = (step - warm) / max(1, total - warm)
        return cfg.lr * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * q)))

    hist = {"config": asdict(cfg), "baselines": baseline_losses(train_patches, heldout_patches), "init": evaluate(model, heldout_patches), "epochs": [], "steps": []}
    g = torch.Generator(device="cpu").manual_seed(cfg.seed + 17)
    gd = torch.Generator(device=dev).manual_seed(cfg.seed + 23)
    step = 0
    bar = tqdm(total=total, desc=f"SWAE {cfg.preset}", disable=not cfg.progress, file=sys.stderr, dynamic_ncols=True)
    model.train()
    for ep in range(cfg.epochs):
        perm = torch.randperm(n, generator=g).to(dev)
        sums = np.zeros(3)
        for k in range(steps_per_epoch):
            for grp in opt.param_groups:
                grp["lr"] = lr_at(step)
            x = train_patches[perm[k * cfg.batch : (k + 1) * cfg.batch]].contiguous(memory_format=fmt)
            recon, z = model(x)
            L = swae_loss(x, recon, z, cfg.lam, cfg.num_projections, generator=gd)
            opt.zero_grad(set_to_none=True)
            L["loss"].backward()
            opt.step()
            step += 1
            vals = [L["loss"].item(), L["recon"].item(), L["swd"].item()]
            sums += vals
            hist["steps"].append(vals)
            bar.update(1)
            if k % 10 == 0:
                bar.set_postfix(loss=f"{L['loss'].item():.4f}", recon=f"{L['recon'].item():.4f}", swd=f"{L['swd'].item():.4f}")
        ev = evaluate(model, heldout_patches)
        rec = {"epoch": ep + 1, "train_loss": sums[0] / steps_per_epoch, "train_recon": sums[1] / steps_per_epoch, "train_swd": sums[2] / steps_per_epoch, **{f"heldout_{k}": v for k, v in ev.items()}}
        hist["epochs"].append(rec)
        if log:
            log(f"epoch {ep + 1}/{cfg.epochs}: train loss {rec['train_loss']:.4f} (recon {rec['train_recon']:.4f}, swd {rec['train_swd']:.4f}); held-out recon {ev['recon']:.4f} (mse {ev['mse']:.4f}, l1 {ev['l1']:.4f}), swd {ev['swd']:.4f}")
    bar.close()
    hist["final"] = hist["epochs"][-1] if hist["epochs"] else hist["init"]
    hist["seconds"] = time.time() - t0
    model.eval()
    return model, hist


def plot_reconstructions(model: SWAE, patches: torch.Tensor, path, num: int = 8, title: str = "") -> Path:
    """Save a PNG: ``num`` patches (top row) over their reconstructions (bottom row), forward pointing up.

    Uses matplotlib's pyplot-free :class:`~matplotlib.figure.Figure`, so the caller's backend (a
    notebook's inline one, say) is left as it is.
    """
    from matplotlib.figure import Figure

    was = model.training
    model.eval()
    dev = next(model.parameters()).device
    x = patches[:num].to(dev)
    with torch.no_grad():
        r, _ = model(x)
    model.train(was)
    x, r = x.cpu().numpy()[:, 0], r.cpu().numpy()[:, 0]
    fig = Figure(figsize=(1.6 * len(x), 3.6))
    axes = fig.subplots(2, len(x), squeeze=False)
    for k in range(len(x)):
        for row, img, name in ((0, x[k], "input"), (1, r[k], "recon")):
            ax = axes[row, k]
            # rows of a patch run rear -> front, columns right -> left: flip both so forward is up, left is left.
            ax.imshow(img[::-1, ::-1], vmin=-1, vmax=1, cmap="terrain")
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_ylabel(name)
    fig.suptitle(title or "SWAE: held-out patches (top) and reconstructions (bottom); forward = up", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    return path


def main(argv=None) -> int:
    """Command line: train a SWAE on Warp-sampled patches and save the fp16 encoder, a PNG and a log."""
    from ..cli import HelpFormatter

    ap = argparse.ArgumentParser(prog="python -m vwarp.encoders.swae", description=__doc__.split("\n")[0], formatter_class=HelpFormatter)
    d = TrainConfig()
    ap.add_argument("--preset", choices=["v4w", "hmmwv"], default=d.preset, help="terrain and patch preset")
    ap.add_argument("--out", required=True, help="output weight file (.pt); the PNG goes next to it. An existing file (such as the shipped "
                    "vwarp/encoders/weights/swae_<preset>.pt, which every training run without --encoder loads: replacing it makes the checkpoints trained "
                    "with it unusable) is kept unless --overwrite")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    ap.add_argument("--patches", type=int, default=d.patches, help="training patches (the original: 50,000)")
    ap.add_argument("--heldout", type=int, default=d.heldout, help="held-out patches for the reported metrics")
    ap.add_argument("--epochs", type=int, default=d.epochs, help="passes over the training patches")
    ap.add_argument("--batch", type=int, default=d.batch, help="patches per Adam step")
    ap.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate (cosine decay to 2 %% of it)")
    ap.add_argument("--lam", type=float, default=d.lam, help="weight of the sliced Wasserstein term")
    ap.add_argument("--projections", type=int, default=d.num_projections, help="random directions of the sliced Wasserstein term")
    ap.add_argument("--normalisation", choices=["minmax", "relative", "none"], default=d.normalisation, help="patch normalisation (the env's must match; minmax is the original's)")
    ap.add_argument("--patch-size", type=float, default=None, help="patch side in m (default: PATCH_SIZE[preset])")
    ap.add_argument("--device", default=d.device, help="torch device of the model (cpu, cuda, cuda:0)")
    ap.add_argument("--warp-device", default=None, help="Warp device of the patch cutter (default: cpu for a CPU model, else cuda:0)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--seed", type=int, default=d.seed, help="seed of the patch poses, the initial weights and the batches")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    from ..cli import add_map_file_args

    ap.add_argument("--train-map", default=None, metavar="PATH", help="beyond the paper: cut the patches from the levels of this elevation-map file (flat ground to the map) instead of the rock testbed")
    add_map_file_args(ap, "--train-map")
    a = ap.parse_args(argv)
    from vwarp.env.patch import PATCH_SIZE

    from ..cli import output_file_error

    def fail(msg):
        print(f"error: {msg}", file=sys.stderr)
        return 2

    for name in ("patches", "heldout", "epochs", "batch", "projections") + (("threads",) if a.threads is not None else ()):
        if getattr(a, name) < 1:
            return fail(f"--{name} must be a positive integer, got {getattr(a, name)}")
    if a.batch > a.patches:
        return fail(f"--batch {a.batch} exceeds --patches {a.patches}")
    for name in ("lr", "lam") + (("patch_size",) if a.patch_size is not None else ()):
        v = getattr(a, name)
        if not (math.isfinite(v) and (v > 0 or (name == "lam" and v == 0))):
            return fail(f"--{name.replace('_', '-')} must be a {'non-negative' if name == 'lam' else 'positive'} number, got {v}")
    try:
        dev = torch.device(a.device)
        if dev.type not in ("cpu", "cuda"):
            raise RuntimeError
        if dev.type == "cuda" and not torch.cuda.is_available():
            return fail(f"--device {a.device}: torch sees no CUDA device here (use cpu)")
    except RuntimeError:
        return fail(f"--device {a.device!r} is not a torch device (cpu, cuda, cuda:0)")
    err = output_file_error(a.out, "--out")
    if err:
        return fail(err)
    if Path(a.out).exists() and not a.overwrite:
        return fail(f"--out {a.out} exists; pass --overwrite to replace it (or choose another file)")

    import warp as wp

    wp.config.quiet = True
    train_map = None
    map_flags = [f"--{k.replace('_', '-')}" for k in ("extent", "z_range", "map_layout", "nodata_fill") if getattr(a, k) is not None]
    if map_flags and a.train_map is None:
        return fail(f"{', '.join(map_flags)} describe the map file of --train-map, which is not given")
    if a.train_map is not None:
        from vwarp.env.patch import coarse_map_warning
        from vwarp.terrain import MapFile

        from ..cli import map_file_options

        try:
            record, m = MapFile.open(a.train_map, **map_file_options(a))
        except ValueError as e:
            return fail(f"--train-map: {e}")
        size = a.patch_size if a.patch_size is not None else PATCH_SIZE[a.preset]
        if min(m.size_x, m.size_y) < size:
            return fail(f"--train-map: the map ({m.size_x:g} x {m.size_y:g} m) is smaller than one {size:g} m patch")
        warning = coarse_map_warning(m, a.preset)
        if warning:
            print(f"warning: --train-map: {warning}", file=sys.stderr)
        train_map = record.to_dict()
    cfg = TrainConfig(
        preset=a.preset, patches=a.patches, heldout=a.heldout, epochs=a.epochs, batch=a.batch, lr=a.lr, lam=a.lam,
        num_projections=a.projections, normalisation=a.normalisation, patch_size=a.patch_size, seed=a.seed,
        device=a.device, warp_device=a.warp_device, threads=a.threads, progress=not a.no_progress, train_map=train_map,
    )
    model, hist = train_swae(cfg)
    # Generalisation: the same metrics on the unseen, more uneven test terrain.
    wdev = cfg.warp_device or ("cpu" if torch.device(cfg.device).type == "cpu" else "cuda:0")
    test_patches = make_patches(cfg.preset, cfg.heldout, 10_007 + cfg.seed, cfg.normalisation, cfg.patch_size, "test", wdev)
    hist["test_terrain"] = evaluate(model, test_patches.to(cfg.device))
    fin, base = hist["final"], hist["baselines"]
    size = cfg.patch_size if cfg.patch_size is not None else PATCH_SIZE[cfg.preset]
    meta = {
        "preset": cfg.preset, "patch_size": float(size), "normalisation": cfg.normalisation,
        "terrain": cfg.terrain if cfg.train_map is None else cfg.train_map["path"], **({"train_map": cfg.train_map} if cfg.train_map else {}),
        "patches": cfg.patches, "epochs": cfg.epochs, "batch": cfg.batch, "lr": cfg.lr, "lam": cfg.lam, "seed": cfg.seed,
        "heldout_recon": float(fin["heldout_recon"]), "heldout_mse": float(fin["heldout_mse"]), "heldout_swd": float(fin["heldout_swd"]),
        "test_terrain_recon": float(hist["test_terrain"]["recon"]), "baseline_pixel_mean_recon": float(base["pixel_mean"]),
        "torch": str(torch.__version__),
    }
    out = Path(a.out)
    meta = save_encoder(model.encoder, out, meta)
    held = make_patches(cfg.preset, 8, 2 * cfg.seed + 1, cfg.normalisation, cfg.patch_size, cfg.terrain, wdev, cfg.train_map)
    png = plot_reconstructions(model, held, out.with_suffix(".png"), title=f"SWAE {cfg.preset} ({size:g} m patches): held-out inputs (top), reconstructions (bottom); held-out recon {fin['heldout_recon']:.4f}")
    # fp16 round trip check on the held-out patches.
    enc16 = load_encoder(out, cfg.device)
    ho = make_patches(cfg.preset, 256, 2 * cfg.seed + 1, cfg.normalisation, cfg.patch_size, cfg.terrain, wdev, cfg.train_map).to(cfg.device)
    model.encoder.eval()
    z32, z16 = encode(model.encoder, ho), encode(enc16, ho)
    dz = (z32 - z16).abs().max().item()
    print(f"held-out recon (MSE+L1) {fin['heldout_recon']:.4f} [mse {fin['heldout_mse']:.4f}, l1 {fin['heldout_l1']:.4f}], swd {fin['heldout_swd']:.4f}; "
          f"before training {hist['init']['recon']:.4f}; baselines {', '.join(f'{k} {v:.4f}' for k, v in base.items())}")
    print(f"test terrain recon {hist['test_terrain']['recon']:.4f}, swd {hist['test_terrain']['swd']:.4f}")
    print(f"saved {out} ({out.stat().st_size / 1e6:.2f} MB, id {meta['id']}), {png}; fp16 latent max |dz| {dz:.2e}; {hist['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
