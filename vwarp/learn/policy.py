"""The paper's actor-critic network (Sec. IV-A) as an rsl-rl model class.

Input: the env's ``"policy"`` group ``[z (64), heading error, speed]``. The 64-d SWAE latent goes through
a *trainable* ``Linear(64, 16)`` (the original code left this mapper random and frozen, a defect), is
concatenated with the two scalars (18-d), then a feature extractor ``18 -> 64 -> 128 -> 64 -> 32`` (ReLU)
and a head of two 64-unit ReLU layers produce the output (action mean, or the value).

Actor and critic are two instances (rsl-rl builds them separately), each with its own feature
extractor: the paper's extractor is "shared" in structure; sharing parameters between PPO's actor and
critic (stable-baselines3's default) is not offered by rsl-rl's optimiser set-up, so each has a copy.

Use in an rsl-rl config::

    "actor": {"class_name": "vwarp.learn.policy:VertiSelectorModel",
              "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0}},
    "critic": {"class_name": "vwarp.learn.policy:VertiSelectorModel"},
"""

from __future__ import annotations

import torch
from torch import nn

from rsl_rl.models import MLPModel

LATENT_DIM = 64
MAPPED_DIM = 16
EXTRACTOR_DIMS = (64, 128, 64, 32)
HEAD_DIMS = (64, 64)


class PaperNet(nn.Module):
    """``x (B, latent_dim + extra) -> (B, output_dim)``: latent mapper, feature extractor, head (all ReLU)."""

    def __init__(self, input_dim: int, output_dim: int, latent_dim: int = LATENT_DIM, mapped_dim: int = MAPPED_DIM, extractor_dims=EXTRACTOR_DIMS, head_dims=HEAD_DIMS):
        super().__init__()
        if input_dim <= latent_dim:
            raise ValueError(f"input of {input_dim} values cannot hold a {latent_dim}-d latent plus extra observations")
        self.latent_dim = latent_dim
        self.mapper = nn.Linear(latent_dim, mapped_dim)
        dims = [mapped_dim + input_dim - latent_dim, *extractor_dims]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.extractor = nn.Sequential(*layers)
        hd = [dims[-1], *head_dims]
        head: list[nn.Module] = []
        for a, b in zip(hd[:-1], hd[1:]):
            head += [nn.Linear(a, b), nn.ReLU()]
        head.append(nn.Linear(hd[-1], output_dim))
        self.head = nn.Sequential(*head)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.mapper(x[..., : self.latent_dim])
        h = self.extractor(torch.cat([z, x[..., self.latent_dim :]], dim=-1))
        return self.head(h)


class VertiSelectorModel(MLPModel):
    """rsl-rl model with the paper's network in place of the plain MLP (observation groups, normalisation,
    distribution, export to TorchScript/ONNX are rsl-rl's)."""

    def __init__(self, obs, obs_groups, obs_set, output_dim, obs_normalization: bool = False, distribution_cfg: dict | None = None, latent_dim: int = LATENT_DIM, mapped_dim: int = MAPPED_DIM):
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims=(8,), activation="relu", obs_normalization=obs_normalization, distribution_cfg=distribution_cfg)
        out = self.distribution.input_dim if self.distribution is not None else output_dim
        self.mlp = PaperNet(self._get_latent_dim(), out, latent_dim=latent_dim, mapped_dim=mapped_dim)
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.mlp)
