"""Keeping the level sampler identical on every rank of a torch.distributed run.

Each rank simulates its own envs (its own seed) and draws levels for them from its own copy of the
sampler. The copies stay identical because every change to a sampler's state is applied on every
rank, in rank order:

* draws are made with ``record=False`` (they do not touch the state); the levels drawn during a
  rollout are gathered from all ranks at its end and recorded with ``note_sampled`` (staleness);
* the finished episodes' ``(levels, scores, successes)`` are gathered and passed to ``update``.

So all ranks sample from the same q. Collectives: two all-gathers of sizes and two of padded tensors
per iteration (gloo on CPU, NCCL on GPUs).
"""

from __future__ import annotations

import torch
import torch.distributed as dist


def rank_seed(seed: int, rank: int, iteration: int = 0) -> int:
    """Torch's seed of rank ``rank``'s exploration noise: after the (identical) networks are built (``iteration`` 0)
    and after a resume at ``iteration`` (the checkpoint holds rank 0's random state)."""
    return int(seed) + 1000003 * int(iteration) + 15485863 * (int(rank) + 1)


def is_distributed() -> bool:
    """True inside an initialised torch.distributed process group of more than one process."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def gather_cat(x: torch.Tensor) -> torch.Tensor:
    """Concatenate the 1-D tensors ``x`` of all ranks in rank order (sizes may differ)."""
    if not is_distributed():
        return x
    world = dist.get_world_size()
    n = torch.tensor([x.numel()], dtype=torch.int64, device=x.device)
    sizes = [torch.zeros_like(n) for _ in range(world)]
    dist.all_gather(sizes, n)
    sizes = [int(s.item()) for s in sizes]
    m = max(sizes)
    padded = torch.zeros(m, dtype=x.dtype, device=x.device)
    padded[: x.numel()] = x.reshape(-1)
    parts = [torch.zeros_like(padded) for _ in range(world)]
    dist.all_gather(parts, padded)
    return torch.cat([p[:s] for p, s in zip(parts, sizes)])


def sync_sampler(sampler, drawn: torch.Tensor, levels: torch.Tensor, scores: torch.Tensor, successes: torch.Tensor) -> None:
    """Apply every rank's draws and finished episodes to this rank's ``sampler`` (identically on all ranks)."""
    all_drawn = gather_cat(drawn.to(torch.int64))
    all_levels = gather_cat(levels.to(torch.int64))
    all_scores = gather_cat(scores.to(torch.float32))
    all_success = gather_cat(successes.to(torch.int64)).bool()
    if all_levels.numel():
        sampler.update(all_levels, all_scores, all_success)
    if all_drawn.numel():
        sampler.note_sampled(all_drawn)


def state_digest(module: torch.nn.Module) -> str:
    """A short hash of a module's parameters (to compare ranks)."""
    import hashlib

    h = hashlib.sha256()
    for k, v in sorted(module.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]
