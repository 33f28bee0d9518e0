"""rsl-rl's OnPolicyRunner with vwarp's safe checkpoints, the curriculum hook and CPU multi-process support.

:class:`VwarpRunner` changes three things of :class:`rsl_rl.runners.OnPolicyRunner`:

* ``save``/``load`` use :mod:`vwarp.learn.checkpoint` (``weights_only=True``) and also store the level
  sampler, the episode-score accumulator and vwarp's run metadata;
* the algorithm is :class:`~vwarp.learn.ppo.CurriculumPPO`, attached to the env's sampler;
* ``_configure_multi_gpu`` also accepts the CPU with the gloo backend (rsl-rl insists on
  ``cuda:{local_rank}`` and NCCL), keeping the rest of rsl-rl's distributed code path.

rsl-rl opens a new TensorBoard writer in every ``learn()`` call and never closes the old one; ``vwarp.train`` learns in
chunks (one per evaluation), so a run would leave one event file (and one writer thread) per chunk, and the last
writer's unflushed scalars would be lost at exit; rsl-rl's W&B/Neptune writers would also be finished after the first
chunk. :class:`VwarpRunner` opens its writer once, in the first ``learn()``, keeps it open across chunks, and
:meth:`VwarpRunner.close_log_writer` finishes, flushes and closes it (an interrupted ``learn()`` aborts and closes it).

It also keeps an in-memory copy of the training state at the end of each completed iteration (an rsl-rl
iteration callback), so that an interrupted run saves that state (:meth:`VwarpRunner.save_last_completed`),
not a policy half-way through its PPO update or a sampler half-way through a rollout.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from rsl_rl.runners import OnPolicyRunner

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint


class VwarpRunner(OnPolicyRunner):
    """OnPolicyRunner for :class:`~vwarp.env.nav_env.TerrainNavEnv` with a level sampler."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu", meta: dict | None = None):
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.meta = dict(meta or {})
        if hasattr(self.alg, "attach_sampler"):
            self.alg.attach_sampler(getattr(env, "sampler", None))
        self._note_first_levels()
        self._last_completed: dict | None = None
        self.iteration_callbacks.append(_keep_completed_state)
        self._open_log_writer = self.logger.init_logging_writer
        self._stop_log_writer = self.logger.stop_logging_writer
        self._abort_log_writer = self.logger.abort_logging_writer
        self._log_writer_open = False
        self.logger.init_logging_writer = self._open_log_writer_once
        self.logger.stop_logging_writer = _keep_open  # learn() ends every chunk with it: the writer lives until close_log_writer
        self.logger.abort_logging_writer = self._abort_and_close_log_writer

    # ------------------------------------------------------------------ TensorBoard
    def _open_log_writer_once(self) -> None:
        """rsl-rl's ``init_logging_writer``, run by the first ``learn()`` only: every later chunk of a run writes to
        the same event file."""
        if not self._log_writer_open:
            self._open_log_writer()
            self._log_writer_open = True

    def close_log_writer(self) -> None:
        """Finish, flush and close the run's log writer (TensorBoard's, or rsl-rl's W&B/Neptune writers, which finish
        their run in ``stop``); the next ``learn()`` opens a new one. Safe to call when none is open."""
        self._release_log_writer(self._stop_log_writer)

    def _abort_and_close_log_writer(self) -> None:
        """What rsl-rl's ``learn()`` calls when it is interrupted or fails: mark an external run aborted, then close."""
        self._release_log_writer(self._abort_log_writer)

    def _release_log_writer(self, finish) -> None:
        writer = getattr(self.logger, "writer", None)
        if writer is not None:
            finish()  # LogWriter.stop / abort (a plain SummaryWriter: nothing)
            if hasattr(writer, "close"):
                writer.close()
        self.logger.writer = None
        self._log_writer_open = False

    def _note_first_levels(self) -> None:
        """Distributed runs: the levels of the episodes a (re)set of all envs started, drawn unrecorded on every
        rank, are recorded identically everywhere (single-process envs record their own draws)."""
        sampler = getattr(self.env, "sampler", None)
        if self.is_distributed and sampler is not None:
            from .distributed import gather_cat

            sampler.note_sampled(gather_cat(self.env.levels.to(torch.int64)))

    # ------------------------------------------------------------------ iteration count
    @property
    def next_iteration(self) -> int:
        """The iteration the next ``learn()`` starts with. rsl-rl (>= 6.1) keeps the last *completed*
        iteration in ``current_learning_iteration`` (None before the first)."""
        c = self.current_learning_iteration
        return 0 if c is None else int(c) + 1

    @next_iteration.setter
    def next_iteration(self, it: int) -> None:
        self.current_learning_iteration = int(it) - 1 if it > 0 else None

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_payload(self, infos: dict | None = None) -> dict:
        """Everything needed to resume: models, optimiser, the last completed iteration (``iter``, -1 for
        none), sampler, score accumulator, metadata."""
        payload = self.alg.save()
        payload["iter"] = self.next_iteration - 1
        payload["infos"] = infos
        payload["meta"] = self.meta
        sampler = getattr(self.env, "sampler", None)
        payload["sampler"] = sampler.state_dict() if sampler is not None else None
        payload["sampler_name"] = getattr(sampler, "name", None)
        acc = getattr(self.alg, "scores", None)
        payload["score_accumulator"] = acc.state_dict() if acc is not None else None
        counter = getattr(self.env, "_counter", None)
        payload["env_episode_counter"] = int(counter.numpy()[0]) if counter is not None else None
        payload["torch_rng"] = torch.get_rng_state()
        if str(self.device).startswith("cuda"):
            payload["torch_cuda_rng"] = torch.cuda.get_rng_state(self.device)
        return payload

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write a safe checkpoint (see :mod:`vwarp.learn.checkpoint`)."""
        if not self._writes_checkpoints:
            return
        p = Path(path)
        log_dir = getattr(self.logger, "log_dir", None)
        if log_dir is not None and p.parent == Path(log_dir):
            p = p.parent / "checkpoints" / p.name  # rsl-rl's periodic saves go to <run>/checkpoints/
        save_checkpoint(p, self.checkpoint_payload(infos))

    @property
    def _writes_checkpoints(self) -> bool:
        """Only rank 0 of a distributed run writes checkpoints."""
        return not (getattr(self, "is_distributed", False) and getattr(self, "gpu_global_rank", 0) != 0)

    @property
    def last_completed_iteration(self) -> int | None:
        """The iteration whose end state :meth:`save_last_completed` writes (None before one completed here)."""
        return None if self._last_completed is None else int(self._last_completed["iter"])

    def save_last_completed(self, path: str) -> None:
        """Write the training state as it was at the end of the last iteration that completed in this process
        (what ``save`` would have written then; :attr:`last_completed_iteration`); nothing when none completed yet.

        For an interrupted run: the live state may be half-way through an iteration (a PPO update that changed
        some minibatches' worth of the weights, a rollout whose draws the sampler has counted)."""
        if self._last_completed is not None and self._writes_checkpoints:
            save_checkpoint(Path(path), self._last_completed)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None) -> dict:
        """Load a safe checkpoint to resume training; returns its ``infos``.

        Restores the models, optimiser, iteration, sampler (keeping this rank's own seed), the env's
        start/goal counter and torch's random state, then resets every env: the checkpoint holds no vehicle
        states, so training goes on with new episodes on levels drawn from the restored sampler, and the
        score accumulator starts empty (the saved unfinished-episode sums belong to episodes that are gone).
        """
        blob = load_checkpoint(path, map_location=map_location or self.device)
        want = self.meta.get("config_id")
        have = (blob.get("meta") or {}).get("config_id")
        if want is not None and have is not None and want != have:
            raise CheckpointError(f"{path} was written by a different run configuration ({have}) than this one ({want})")
        from ..encoders.swae import other_encoder

        swae = other_encoder(blob, getattr(self.env, "encoder", None))
        if swae is not None:
            raise CheckpointError(
                f"{path} was trained with the SWAE encoder {swae[0]}, but this run's encoder file now holds {swae[1]} "
                "(retrained or replaced since): its latents would mean something else to the policy; restore that encoder or start a new run"
            )
        try:
            load_iteration = self.alg.load(blob, load_cfg, strict)
        except (RuntimeError, KeyError) as e:
            raise CheckpointError(f"{path} does not match this model: {str(e).splitlines()[0]}") from e
        if load_iteration:
            self.next_iteration = int(blob["iter"]) + 1
        sampler = getattr(self.env, "sampler", None)
        if sampler is not None and blob.get("sampler") is not None:
            if blob.get("sampler_name") not in (None, getattr(sampler, "name", None)):
                raise CheckpointError(f"{path} holds a {blob['sampler_name']!r} sampler, this run uses {sampler.name!r}")
            try:
                sampler.load_state_dict(blob["sampler"], keep_seed=True)
            except ValueError as e:
                raise CheckpointError(f"{path} does not match this run's sampler: {e}") from e
        counter = getattr(self.env, "_counter", None)
        if counter is not None and blob.get("env_episode_counter") is not None:
            counter.fill_(int(blob["env_episode_counter"]))
        if isinstance(blob.get("torch_rng"), torch.Tensor):
            torch.set_rng_state(blob["torch_rng"].cpu())
        if isinstance(blob.get("torch_cuda_rng"), torch.Tensor) and str(self.device).startswith("cuda"):
            torch.cuda.set_rng_state(blob["torch_cuda_rng"].cpu(), self.device)
        if getattr(self, "is_distributed", False) and self.gpu_global_rank > 0:
            # the checkpoint holds rank 0's random state: the other ranks go on with streams of their own
            from .distributed import rank_seed

            torch.manual_seed(rank_seed(self.meta.get("seed", 0), self.gpu_global_rank, blob.get("iter", 0)))
        if hasattr(self.env, "reset"):
            self.env.reset()
            self._note_first_levels()
        acc = getattr(self.alg, "scores", None)
        if acc is not None:
            acc.reset()
        return blob.get("infos")

    # ------------------------------------------------------------------ distributed
    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU set-up, which also accepts CPU processes with the gloo backend."""
        world = int(os.getenv("WORLD_SIZE", "1"))
        if world <= 1 or str(self.device).startswith("cuda"):
            return super()._configure_multi_gpu()
        self.gpu_world_size = world
        self.is_distributed = True
        self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
        self.gpu_global_rank = int(os.getenv("RANK", "0"))
        self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank, "world_size": world}
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="gloo", rank=self.gpu_global_rank, world_size=world)


def _detached_copy(x):
    """A copy of nested dicts/lists of tensors and plain data whose tensors no longer share memory with ``x``'s."""
    if isinstance(x, torch.Tensor):
        return x.detach().clone()
    if isinstance(x, dict):
        return {k: _detached_copy(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_detached_copy(v) for v in x)
    if hasattr(x, "copy") and hasattr(x, "dtype"):  # numpy arrays and scalars
        return x.copy()
    return x


def _keep_open() -> None:
    """Stands in for rsl-rl's ``stop_logging_writer`` at the end of each ``learn()`` chunk (see the module docstring)."""


def _keep_completed_state(runner: VwarpRunner, it: int, loss_dict: dict, stats_dict: dict) -> None:
    """rsl-rl iteration callback: remember the state at the end of iteration ``it`` (device copies, no file)."""
    runner._last_completed = _detached_copy(runner.checkpoint_payload())
