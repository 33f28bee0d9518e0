"""The paper's actor-critic network (Sec. IV-A) as an rsl-rl model class.

Input: the env's ``"policy"`` group ``[z (64), heading error, speed]`` (followed by the groups a run adds beyond the
paper: ``"relief"`` (1), ``"height_scan"`` (64), the critic's ``"privileged"`` (5)). The 64-d SWAE latent goes through
a *trainable* ``Linear(64, 16)`` (the original code left this mapper random and frozen, a defect), is
concatenated with the two scalars (18-d; plus the added inputs), then a feature extractor ``18 -> 64 -> 128 -> 64 -> 32`` (ReLU)
and a head of two 64-unit ReLU layers produce the output (action mean, or the value).

Actor and critic are two instances (rsl-rl builds them separately), each with its own feature
extractor: the paper's extractor is "shared" in structure; sharing parameters between PPO's actor and
critic (stable-baselines3's default) is not offered by rsl-rl's optimiser set-up, so each has a copy.

Beyond the paper, ``action_prior="goal"`` makes the actor *residual* over straight-to-goal: its action
mean is the network's output plus the optimistic planner's action (steering ``clamp(3 * heading_error)``,
full speed), computed from the raw heading-error observation inside the network, so that evaluation, the
viewer and the exported models all see the same policy. At initialisation (last layer scaled to ~0) the
policy is straight-to-goal plus exploration noise; PPO learns the corrections.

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

#: action priors an actor can be residual over (None: the paper's actor)
ACTION_PRIORS = (None, "goal")
#: straight-to-goal's steering gain on the heading-error observation (heading error / pi)
GOAL_PRIOR_GAIN = 3.0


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


class GoalPriorNet(nn.Module):
    """``net`` plus the straight-to-goal action ``[clamp(3 * e, -1, 1), 1]``, where ``e`` is the raw
    heading-error observation (heading error / pi, column ``index`` of the input before normalisation).

    The input arrives normalised by rsl-rl's ``obs_normalizer`` (``(x - mean) / (std + eps)``); the raw
    value is recovered from ``normalizer``'s statistics (a submodule here, so copies of this network, as
    the exporters make, carry them). Only the first two outputs (the action mean) get the prior.
    """

    def __init__(self, net: nn.Module, normalizer: nn.Module, index: int, gain: float = GOAL_PRIOR_GAIN):
        super().__init__()
        self.net = net
        self.normalizer = normalizer
        self.index = int(index)
        self.gain = float(gain)
        last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():  # start at the prior: the residual is ~0
            last.weight.mul_(0.01)
            last.bias.zero_()

    def raw_heading_error(self, x: torch.Tensor) -> torch.Tensor:
        e = x[..., self.index]
        n = self.normalizer
        if hasattr(n, "_mean"):
            e = e * (n._std[0, self.index] + n.eps) + n._mean[0, self.index]
        return e

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.net(x)
        steer = torch.clamp(self.gain * self.raw_heading_error(x), -1.0, 1.0)
        prior = torch.stack([steer, torch.ones_like(steer)], dim=-1)
        return torch.cat([out[..., :2] + prior, out[..., 2:]], dim=-1)


class VertiSelectorModel(MLPModel):
    """rsl-rl model with the paper's network in place of the plain MLP (observation groups, normalisation,
    distribution, export to TorchScript/ONNX are rsl-rl's). ``action_prior="goal"``: residual over
    straight-to-goal (:class:`GoalPriorNet`; the heading error is the first value after the latent)."""

    def __init__(self, obs, obs_groups, obs_set, output_dim, obs_normalization: bool = False, distribution_cfg: dict | None = None, latent_dim: int = LATENT_DIM, mapped_dim: int = MAPPED_DIM, action_prior: str | None = None):
        if action_prior not in ACTION_PRIORS:
            raise ValueError(f"unknown action prior {action_prior!r}; choose one of {ACTION_PRIORS}")
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims=(8,), activation="relu", obs_normalization=obs_normalization, distribution_cfg=distribution_cfg)
        out = self.distribution.input_dim if self.distribution is not None else output_dim
        if not isinstance(out, int):  # e.g. rsl-rl's heteroscedastic / Beta distributions: several output heads
            raise ValueError(
                f"the paper's network has one output head; {type(self.distribution).__name__} needs {out} "
                "(use rsl-rl's GaussianDistribution, as vwarp.train does)"
            )
        self.mlp = PaperNet(self._get_latent_dim(), out, latent_dim=latent_dim, mapped_dim=mapped_dim)
        if self.distribution is not None:
            self.distribution.init_mlp_weights(self.mlp)
        if action_prior == "goal":
            self.mlp = GoalPriorNet(self.mlp, self.obs_normalizer, index=latent_dim)
