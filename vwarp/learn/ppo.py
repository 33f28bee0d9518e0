"""rsl-rl's PPO with the curriculum hook: per-episode scores from the rollout feed the level sampler.

:class:`CurriculumPPO` is rsl-rl's :class:`~rsl_rl.algorithms.PPO` unchanged, plus bookkeeping:

* ``process_env_step`` records, per step, which level each env played and whether the episode that
  ended there succeeded (``extras["episode_level"]``, ``extras["success"]`` from :class:`TerrainNavEnv`);
* in a multi-process run, the sampler copies of all ranks are kept identical (:mod:`vwarp.learn.distributed`);
* ``compute_returns`` runs PPO's GAE, then scores every episode that ended in the rollout from the raw
  GAE (``returns - values``, before PPO normalises the advantages) with an
  :class:`~vwarp.learn.scores.EpisodeScoreAccumulator` (episodes spanning rollouts are scored over
  their whole length) and calls ``sampler.update(levels, scores, successes)``.

Attach the env's sampler with :meth:`attach_sampler` after the runner is built.
"""

from __future__ import annotations

import torch

from rsl_rl.algorithms import PPO

from .distributed import is_distributed, sync_sampler
from .scores import EpisodeScoreAccumulator


class CurriculumPPO(PPO):
    """PPO whose rollouts also score the levels of finished episodes for a level sampler.

    Extra keyword argument ``score_kind``: ``"gae"`` (default, paper Eq. 5), ``"value_l1"`` or ``"original"``.
    """

    def __init__(self, *args, score_kind: str = "gae", **kwargs):
        super().__init__(*args, **kwargs)
        st = self.storage
        self.score_kind = score_kind
        T, N = st.num_transitions_per_env, st.num_envs
        self.scores = EpisodeScoreAccumulator(N, device=self.device, kind=score_kind, gamma=self.gamma)
        self._levels = torch.zeros(T, N, dtype=torch.int64, device=self.device)
        self._success = torch.zeros(T, N, dtype=torch.bool, device=self.device)
        self._drawn = torch.zeros(T, N, dtype=torch.int64, device=self.device)
        self._reset = torch.zeros(T, N, dtype=torch.bool, device=self.device)
        self._step = 0
        self.sampler = None
        self.last_update: dict | None = None

    def attach_sampler(self, sampler) -> None:
        """Feed the scores of finished episodes to ``sampler`` (an :class:`~vwarp.curriculum.LevelSampler`)."""
        self.sampler = sampler

    def process_env_step(self, obs, rewards, dones, extras):
        t = self._step % self.storage.num_transitions_per_env
        if "episode_level" in extras:
            self._levels[t].copy_(extras["episode_level"])
            self._success[t].copy_(extras["success"])
        if "next_level" in extras:
            self._drawn[t].copy_(extras["next_level"])
            self._reset[t].copy_(extras["terminated"])
        self._step += 1
        return super().process_env_step(obs, rewards, dones, extras)  # rsl-rl >= 6.1 logs what it returns

    def compute_returns(self, obs) -> None:
        super().compute_returns(obs)
        st = self.storage
        env_ids, scores = self.scores.accumulate(st.rewards, st.values, st.returns, st.dones)
        steps = self.scores.last_steps
        levels = self._levels[steps, env_ids]
        success = self._success[steps, env_ids]
        self.last_update = {"levels": levels, "scores": scores, "successes": success}
        if self.sampler is not None:
            if is_distributed():
                # every rank applies all ranks' draws and episodes in rank order: identical samplers
                drawn = self._drawn[: self._step][self._reset[: self._step]]
                sync_sampler(self.sampler, drawn, levels, scores, success)
            elif levels.numel() > 0:
                self.sampler.update(levels, scores, success)
        self._step = 0
