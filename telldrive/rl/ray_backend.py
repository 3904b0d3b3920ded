"""Rollout workers as Ray actors: `telldrive train --backend ray` (`pip install telldrive[ray]`).

Each worker is an actor holding a contiguous range of the run's envs and a CPU copy of the
policy. Each iteration the trainer puts the weights in the object store once, every worker runs
``collect_rollout`` on its envs for its part of the iteration's ``RolloutTask``, and the trainer
merges the shards and runs the PPO update and teacher constraint as the local backend does. A
rollout is a pure function of the weights and the task (telldrive.rl.rollout), so the shards
merge into the rollout a single process with all the envs collects, and a worker that died or
failed is replaced and its shard redone with the same result.

Only this module imports Ray, and only when a ray backend is built.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import torch
from torch.nn import Module

from telldrive.rl.config import TrainConfig
from telldrive.rl.rollout import (
    Labeler,
    RolloutShard,
    RolloutTask,
    Stop,
    TeacherLabeller,
    collect_rollout,
    merge_shards,
)

__all__ = ["RayRollouts", "RayUnavailable", "RolloutWorker", "split_envs"]

#: How often one rollout shard is retried on a fresh worker before the iteration fails.
MAX_RETRIES = 3


class RayUnavailable(RuntimeError):
    """Ray is not installed (the ``ray`` extra)."""


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayUnavailable(
            "the ray backend needs Ray: pip install 'telldrive[ray]' (or the ray package)"
        ) from None
    return ray


def split_envs(num_envs: int, num_workers: int) -> list[tuple[int, int]]:
    """Contiguous env ranges [start, stop), as even as possible, one per worker."""
    if not 1 <= num_workers <= num_envs:
        raise ValueError(
            f"num_workers must be between 1 and num_envs ({num_envs}), got {num_workers}"
        )
    base, extra = divmod(num_envs, num_workers)
    bounds, start = [], 0
    for k in range(num_workers):
        stop = start + base + (k < extra)
        bounds.append((start, stop))
        start = stop
    return bounds


class RolloutWorker:
    """One rollout worker (a Ray actor): its envs, all in its own process, and a policy copy."""

    def __init__(self, cfg_json: str, num_envs: int, perm: list[int]) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        torch.set_num_threads(1)
        from telldrive.rl.envs import make_vector_env
        from telldrive.rl.networks import StudentPolicy

        self.cfg = TrainConfig.model_validate_json(cfg_json)
        # All of the worker's envs in its own process: the actor is the unit of parallelism.
        self.envs = make_vector_env(self.cfg.model_copy(update={"num_envs": num_envs}), num_envs)
        obs_space = self.envs.single_observation_space
        assert obs_space.shape is not None
        obs_dim = 1
        for d in obs_space.shape:
            obs_dim *= int(d)
        self.n_actions = len(perm)
        self.perm = perm
        self.policy = StudentPolicy(
            obs_dim, self.n_actions, self.cfg.algo, self.cfg.hidden, self.cfg.heads, self.cfg.critic
        )
        self.teacher: Any = None

    def info(self) -> dict[str, Any]:
        import socket

        return {"pid": os.getpid(), "host": socket.gethostname()}

    def load(self, weights: dict[str, torch.Tensor]) -> float:
        """Load the weights; the seconds it took (the bench's broadcast probe)."""
        t0 = time.perf_counter()
        self.policy.load_state_dict(weights)
        return time.perf_counter() - t0

    def rollout(self, weights: dict[str, torch.Tensor], task: RolloutTask) -> RolloutShard:
        t0 = time.perf_counter()
        self.policy.load_state_dict(weights)
        t1 = time.perf_counter()
        labeller = TeacherLabeller(self._teacher, self.cfg.advice_deadline, self.perm)
        label = labeller.column if task.guided and task.guide_prob > 0 else None
        shard = collect_rollout(self.policy, self.envs, task, self.n_actions, label)
        assert shard is not None
        shard.teacher_requests, shard.teacher_misses = labeller.requests, labeller.misses
        shard.timings = {"load_s": t1 - t0, "rollout_s": time.perf_counter() - t1}
        return shard

    def _teacher(self) -> Any:
        """The worker's own teacher, made when it first labels."""
        if self.teacher is None:
            from telldrive.rl.teacher import make_teacher

            self.teacher = make_teacher(self.cfg)
        return self.teacher

    def close(self) -> None:
        self.envs.close()


@dataclass
class Timings:
    """The last iteration's rollout, in seconds: ``put_s`` to put the weights in the object
    store, ``wall_s`` from then to the merged rollout, ``worker_s`` the slowest worker's own
    rollout (``wall_s - worker_s`` is what dispatching, the weights' transfer and loading, and
    gathering and merging the shards cost)."""

    put_s: float = 0.0
    wall_s: float = 0.0
    worker_s: float = 0.0
    load_s: float = 0.0

    @property
    def overhead_s(self) -> float:
        return self.put_s + max(self.wall_s - self.worker_s, 0.0)


class RayRollouts:
    """The ray backend's rollouts: ``num_workers`` actors over the run's ``cfg.num_envs`` envs.

    Connects to ``address`` (a cluster's ``host:6379``, ``ray://host:10001`` for Ray Client,
    ``auto``), or uses the Ray that this process already initialized, or starts a local one.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        num_workers: int,
        perm: list[int],
        address: str | None = None,
        max_retries: int = MAX_RETRIES,
        stop: Stop | None = None,
    ) -> None:
        self.ray = _ray()
        self.stop = stop
        self.bounds = split_envs(cfg.num_envs, num_workers)
        self.max_retries = max_retries
        self._owns_ray = False
        if not self.ray.is_initialized():
            self.ray.init(address=address, logging_level="WARNING", log_to_driver=False)
            self._owns_ray = True
        self._cfg_json = cfg.model_dump_json()
        self._perm = list(perm)
        self._cls = self.ray.remote(num_cpus=1, max_restarts=0)(RolloutWorker)
        self.actors: list[Any] = [self._spawn(k) for k in range(num_workers)]
        #: Workers replaced so far (died, were killed, or raised).
        self.replaced = 0
        #: Rollouts collected (or begun) so far.
        self.calls = 0
        self.timings = Timings()

    def _spawn(self, k: int) -> Any:
        start, stop = self.bounds[k]
        return self._cls.remote(self._cfg_json, stop - start, self._perm)

    def replace(self, k: int) -> None:
        """A fresh worker k (its envs built anew)."""
        import contextlib

        with contextlib.suppress(Exception):
            self.ray.kill(self.actors[k], no_restart=True)
        self.actors[k] = self._spawn(k)
        self.replaced += 1

    def record_fields(self) -> dict[str, Any]:
        """Workers replaced so far, and the last rollout's overhead."""
        return {"workers_replaced": self.replaced, "ray_overhead_s": self.timings.overhead_s}

    def put_weights(self, policy: torch.nn.Module) -> Any:
        return self.ray.put(policy.state_dict())

    def collect(
        self, policy: Module, task: RolloutTask, label: Labeler | None = None
    ) -> RolloutShard | None:
        """The merged rollout of all workers (None if ``self.stop()`` turned true first).

        ``label`` is the caller's labeller, unused: each worker labels its states step-wise with
        a teacher of its own (``make_teacher(cfg)``) and reports its requests and misses.
        """
        ray = self.ray
        self.calls += 1
        t0 = time.perf_counter()
        weights = self.put_weights(policy)  # once; every worker reads the same object
        t1 = time.perf_counter()
        parts = [task.part(start, stop) for start, stop in self.bounds]
        pending = {self._submit(k, weights, parts[k]): k for k in range(len(self.actors))}
        shards: list[RolloutShard | None] = [None] * len(self.actors)
        failures = [0] * len(self.actors)
        while pending:
            if self.stop is not None and self.stop():
                return None
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.2)
            for ref in ready:
                k = pending.pop(ref)
                try:
                    shards[k] = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    failures[k] += 1
                    if failures[k] > self.max_retries:
                        raise RuntimeError(
                            f"rollout worker {k} failed {failures[k]} times: {exc}"
                        ) from exc
                    self.replace(k)
                    pending[self._submit(k, weights, parts[k])] = k
        t2 = time.perf_counter()
        done = [s for s in shards if s is not None]
        merged = merge_shards(done)
        self.timings = Timings(
            put_s=t1 - t0,
            wall_s=t2 - t1,
            worker_s=max(s.timings.get("rollout_s", 0.0) for s in done),
            load_s=max(s.timings.get("load_s", 0.0) for s in done),
        )
        return merged

    def _submit(self, k: int, weights: Any, task: RolloutTask) -> Any:
        return self.actors[k].rollout.remote(weights, task)

    def close(self) -> None:
        import contextlib

        for actor in self.actors:
            with contextlib.suppress(Exception):
                self.ray.kill(actor, no_restart=True)
        self.actors = []
        if self._owns_ray:
            self.ray.shutdown()
            self._owns_ray = False
