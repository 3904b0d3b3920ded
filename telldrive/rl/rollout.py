"""The rollout: one function that both training backends run (telldrive.rl.trainer, ray_backend).

A rollout is a pure function of the policy's weights and a ``RolloutTask``: the reset seed of
each env, the seed of each env's own sampling generator, the length, and the teacher phase. Each
env draws its actions from its own generator, and the policy sees observations in blocks of
``ROW_BLOCK`` rows (padded), so what env i does does not depend on which other envs share its
process: W Ray workers with E envs each collect exactly the rollout of one process with W * E
envs (same machine and libraries), and a failed worker's rollout can be redone bit for bit.

Why blocks: a CPU BLAS (MKL, OpenBLAS) chooses its kernels by CPU and by matrix shape, so the
same row multiplied inside a batch of 3 and a batch of 16 may differ in its last bit (seen with
MKL on AVX-512). ``forward`` therefore never hands the network a shape that depends on the batch:
each call is one block of exactly ``ROW_BLOCK`` rows, and env ``i`` always sits at row
``i % ROW_BLOCK`` of its block, whichever envs share the process. A row's numbers are then the
output of the same kernel at the same place, on every CPU.
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch.nn import Module

from telldrive.rl.buffer import Rollout
from telldrive.schemas import Advice, Scene

#: Rows of every rollout forward pass: one fixed shape, so one set of BLAS kernels (see above).
ROW_BLOCK = 8

#: Step-wise teacher labelling: a column of scenes (JSON, None for no scene) to one teacher
#: probability vector per env (in env-action order), None where the teacher did not answer.
Labeler = Callable[[list[str | None]], list[np.ndarray | None]]
#: Polled while a rollout runs: true when the run is asked to stop (the rollout is dropped).
Stop = Callable[[], bool]


def derive_seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])


def reset_seeds(seed: int, iteration: int, envs: Sequence[int]) -> list[int]:
    """The reset seed of each env (by its index in the run) at an iteration."""
    return [derive_seed(seed, iteration, 3, i) % (2**31) for i in envs]


def sampler_seeds(seed: int, iteration: int, envs: Sequence[int]) -> list[int]:
    """The seed of each env's action-sampling generator at an iteration."""
    return [derive_seed(seed, iteration, 4, i) for i in envs]


#: A scaled reward's bound (Stable-Baselines3's VecNormalize clip_reward).
REWARD_CLIP = 10.0


@dataclass(frozen=True)
class RolloutTask:
    """All a rollout depends on besides the weights (and the envs' construction)."""

    steps: int  # T: steps per env
    reset_seeds: list[int]  # one per env
    sampler_seeds: list[int]  # one per env
    guided: bool  # the teacher phase: envs return their Scenes
    guide_prob: float  # act on the teacher's advice with this probability (labels step-wise)
    gamma: float  # bootstraps time-limit truncations (0: they are not bootstrapped)
    first_env: int = 0  # the run-wide index of this task's first env (its row in ``forward``)
    #: rewards are divided by this and clipped to +-REWARD_CLIP (1: kept as the env gives them)
    reward_scale: float = 1.0

    def part(self, start: int, stop: int) -> RolloutTask:
        """The task of envs [start, stop)."""
        return RolloutTask(
            self.steps,
            self.reset_seeds[start:stop],
            self.sampler_seeds[start:stop],
            self.guided,
            self.guide_prob,
            self.gamma,
            self.first_env + start,
            self.reward_scale,
        )


@dataclass
class RolloutShard:
    """A rollout of some envs, [T, E]; shards of disjoint envs merge along the env axis."""

    rollout: Rollout
    last_values: np.ndarray  # [E] V(s_T)
    #: [T][E] scene JSON of each state, for labelling after the rollout (teacher phase without
    #: step-wise guidance); empty otherwise.
    scenes: list[list[str | None]]
    advice_mask: np.ndarray  # [T, E] the teacher labelled this state
    teacher_probs: np.ndarray  # [T, E, A]
    ep_return: np.ndarray  # [T, E] return of the episode that ended at (t, e), else NaN
    ep_success: np.ndarray  # [T, E] its success (0/1), else NaN
    #: [T, E] the env's rewards, before ``reward_scale`` and the timeout bootstrap
    raw_rewards: np.ndarray
    #: [T, E] whether the episode that ended at (t, e) crashed (0/1), else NaN
    ep_crashed: np.ndarray | None = None
    #: Teacher requests and misses of a remote worker's step-wise labelling (the local backend
    #: counts its own).
    teacher_requests: int = 0
    teacher_misses: int = 0
    #: Seconds the worker spent (set by remote workers; the bench reads them).
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def num_envs(self) -> int:
        return int(self.rollout.actions.shape[1])

    def episodes(self) -> tuple[list[float], list[float]]:
        """Returns and successes of the episodes that ended, in (step, env) order."""
        done = ~np.isnan(self.ep_return)
        return self.ep_return[done].tolist(), self.ep_success[done].tolist()


def merge_shards(shards: Sequence[RolloutShard]) -> RolloutShard:
    """The shards of consecutive env ranges as one rollout (the envs in the shards' order), in
    new arrays (a shard from Ray's object store is read-only)."""

    def cat(get: Callable[[RolloutShard], np.ndarray]) -> np.ndarray:
        return np.concatenate([get(s) for s in shards], axis=1)

    def field_of(name: str) -> Callable[[RolloutShard], np.ndarray]:
        return lambda s: getattr(s.rollout, name)

    rollout = Rollout(**{k: cat(field_of(k)) for k in Rollout.__dataclass_fields__})
    steps = rollout.actions.shape[0]
    scenes: list[list[str | None]] = []
    if any(s.scenes for s in shards):
        scenes = [
            [x for s in shards for x in (s.scenes[t] if s.scenes else [None] * s.num_envs)]
            for t in range(steps)
        ]
    return RolloutShard(
        rollout=rollout,
        last_values=np.concatenate([s.last_values for s in shards]),
        scenes=scenes,
        advice_mask=cat(lambda s: s.advice_mask),
        teacher_probs=cat(lambda s: s.teacher_probs),
        ep_return=cat(lambda s: s.ep_return),
        ep_success=cat(lambda s: s.ep_success),
        ep_crashed=None
        if any(s.ep_crashed is None for s in shards)
        else cat(lambda s: s.ep_crashed),  # type: ignore[arg-type,return-value]
        teacher_requests=sum(s.teacher_requests for s in shards),
        teacher_misses=sum(s.teacher_misses for s in shards),
        raw_rewards=cat(lambda s: s.raw_rewards),
    )


def forward(
    policy: torch.nn.Module, obs: np.ndarray, env_ids: Sequence[int] | np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Log-probabilities [N, A] and values [N] of the policy for the rows ``obs`` of the envs
    ``env_ids`` (run-wide indices; default 0..N-1).

    Each network call is one block of exactly ``ROW_BLOCK`` rows with env ``i`` at row
    ``i % ROW_BLOCK`` (zeros elsewhere), so that each row's numbers depend on that row alone:
    not on the batch size, the other envs, or the CPU's choice of kernel by shape.
    """
    n = obs.shape[0]
    ids = np.arange(n) if env_ids is None else np.asarray(env_ids, np.int64)
    if ids.shape != (n,):
        raise ValueError(f"env_ids: {ids.shape[0]} ids for {n} rows")
    x = torch.as_tensor(obs, dtype=torch.float32)
    slot, block_of = ids % ROW_BLOCK, ids // ROW_BLOCK
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # rows, log-probs, values
    with torch.inference_mode():
        for b in np.unique(block_of):
            rows = np.flatnonzero(block_of == b)
            if len(np.unique(slot[rows])) != len(rows):
                raise ValueError("env_ids: an env appears twice in one forward pass")
            block = x.new_zeros((ROW_BLOCK, *x.shape[1:]))
            block[torch.as_tensor(slot[rows])] = x[torch.as_tensor(rows)]
            out = policy(block)
            lp = out.logits - out.logits.logsumexp(dim=-1, keepdim=True)
            parts.append((rows, lp.numpy()[slot[rows]], out.value.numpy()[slot[rows]]))
    n_actions = parts[0][1].shape[1] if parts else 0
    log_probs, values = np.empty((n, n_actions), np.float32), np.empty(n, np.float32)
    for rows, lp_rows, v_rows in parts:
        log_probs[rows], values[rows] = lp_rows, v_rows
    return log_probs, values


def sample(log_probs: np.ndarray, u: float) -> int:
    """The action of one row of log-probabilities for a uniform draw u (inverse CDF)."""
    cdf = np.cumsum(np.exp(log_probs.astype(np.float64)))
    return int(min(np.searchsorted(cdf, u * cdf[-1], side="right"), len(cdf) - 1))


def advise_within(
    teacher: Any, scenes: list[Scene], deadline_s: float | None
) -> list[Advice | None]:
    """The teacher's advice for a batch within the deadline (None: however long it takes); a
    missing answer is None."""
    if deadline_s is None:
        return list(teacher.advise(scenes))
    pool = cf.ThreadPoolExecutor(max_workers=1)
    try:
        fut = pool.submit(teacher.advise, scenes)
        result: list[Advice | None] = list(fut.result(timeout=deadline_s))
    except (cf.TimeoutError, Exception):
        result = [None] * len(scenes)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    return (result + [None] * len(scenes))[: len(scenes)]


class TeacherLabeller:
    """Teacher labels for the states of a rollout: each scene's advice as a probability vector
    in env-action order (``perm`` maps the teacher's), asked within ``deadline_s`` (None: waited
    for); a missing answer is None (masked out). ``requests`` and ``misses`` count what was
    asked and missed.

    ``column`` labels one step's scenes (step-wise guidance, ``--guide-prob``), ``rollout`` all
    the scenes of a rollout after it. ``teacher`` is called on first use (a Ray worker makes
    its own teacher only when it labels)."""

    def __init__(
        self, teacher: Callable[[], Any], deadline_s: float | None, perm: Sequence[int]
    ) -> None:
        self._teacher = teacher
        self.deadline_s = deadline_s
        self.perm = list(perm)
        self.requests = 0
        self.misses = 0

    def advise(self, scenes: list[Scene]) -> list[Advice | None]:
        result = advise_within(self._teacher(), scenes, self.deadline_s)
        self.requests += len(scenes)
        self.misses += sum(r is None for r in result)
        return result

    def vector(self, advice: Advice) -> np.ndarray:
        return np.asarray(advice.probability_vector(), np.float32)[self.perm]

    def column(self, column: list[str | None]) -> list[np.ndarray | None]:
        """One step's scenes (JSON, None where an env has none) to probability vectors."""
        cells = [e for e, s in enumerate(column) if s is not None]
        scenes = [Scene.model_validate_json(column[e] or "") for e in cells]
        out: list[np.ndarray | None] = [None] * len(column)
        for e, a in zip(cells, self.advise(scenes) if cells else [], strict=True):
            if a is not None:
                out[e] = self.vector(a)
        return out

    def rollout(self, scenes: list[list[str | None]], mask: np.ndarray, probs: np.ndarray) -> None:
        """A rollout's scenes ``[T][E]``, asked in one batch: ``probs[t, e]`` and
        ``mask[t, e]`` set where the teacher answered."""
        cells = [(t, e) for t, col in enumerate(scenes) for e, s in enumerate(col) if s is not None]
        if not cells:
            return
        advice = self.advise([Scene.model_validate_json(scenes[t][e] or "") for t, e in cells])
        for (t, e), a in zip(cells, advice, strict=True):
            if a is not None:
                probs[t, e], mask[t, e] = self.vector(a), True


def scene_column(info: dict[str, Any], n: int) -> list[str | None]:
    if "scene" not in info:
        return [None] * n
    mask = info.get("_scene", np.ones(n, bool))
    return [str(info["scene"][e]) if mask[e] else None for e in range(n)]


def collect_rollout(
    policy: torch.nn.Module,
    envs: Any,
    task: RolloutTask,
    n_actions: int,
    label: Labeler | None = None,
    stop: Stop | None = None,
) -> RolloutShard | None:
    """Run ``task`` on ``envs`` (a vector env of ``len(task.reset_seeds)`` SceneInfo envs).

    During the teacher phase (``task.guided``) the envs return their Scenes: with
    ``task.guide_prob > 0`` each step's states are labelled at once by ``label`` and an env acts
    on the teacher's action with that probability; otherwise the scenes come back in the shard
    for labelling after the rollout. None when ``stop()`` turned true mid-rollout.
    """
    n, T = len(task.reset_seeds), task.steps
    env_ids = task.first_env + np.arange(n)
    step_labels = task.guided and task.guide_prob > 0
    if step_labels and label is None:
        raise ValueError("step-wise teacher guidance needs a labeller")
    envs.call("set_scenes", task.guided)
    obs, info = envs.reset(seed=list(task.reset_seeds))
    gens = [np.random.default_rng(s) for s in task.sampler_seeds]
    ro = Rollout.empty(T, n, tuple(obs.shape[1:]))
    scenes: list[list[str | None]] = []
    advice_mask = np.zeros((T, n), bool)
    teacher_probs = np.zeros((T, n, n_actions), np.float32)
    ep_return = np.full((T, n), np.nan)
    ep_success = np.full((T, n), np.nan)
    ep_crashed = np.full((T, n), np.nan)
    running = np.zeros(n)
    raw_rewards = np.zeros((T, n), np.float32)
    for t in range(T):
        if stop is not None and stop():
            return None
        column: list[str | None] = scene_column(info, n) if task.guided else [None] * n
        if task.guided and not step_labels:
            scenes.append(column)
        log_probs, values = forward(policy, obs, env_ids)
        draws = [g.random(2) for g in gens]  # [action, guide coin]: two per env and step
        act = np.array([sample(log_probs[e], draws[e][0]) for e in range(n)], np.int64)
        if step_labels:
            assert label is not None
            for e, vec in enumerate(label(column)):
                if vec is None:
                    continue
                teacher_probs[t, e], advice_mask[t, e] = vec, True
                if draws[e][1] < task.guide_prob:
                    act[e] = int(np.argmax(vec))
        ro.obs[t], ro.actions[t] = obs, act
        ro.logp[t] = log_probs[np.arange(n), act]
        ro.values[t] = values
        obs, reward, terminated, truncated, info = envs.step(act)
        reward = reward.astype(np.float32)
        running += reward
        raw_rewards[t] = reward
        if task.reward_scale != 1.0:
            reward = np.clip(reward / np.float32(task.reward_scale), -REWARD_CLIP, REWARD_CLIP)
        done = terminated | truncated
        if task.gamma and np.any(truncated):  # bootstrap time-limit truncations: V(final_obs)
            idx = np.flatnonzero(truncated)
            _, v_final = forward(
                policy, np.stack([info["final_obs"][e] for e in idx]), env_ids[idx]
            )
            reward[idx] += task.gamma * v_final * (~terminated[idx])
        ro.rewards[t], ro.dones[t] = reward, done
        for k in np.flatnonzero(done):
            ep_return[t, k] = running[k]
            ep_success[t, k] = float(info["final_info"]["success"][k])
            ep_crashed[t, k] = float(info["final_info"]["crashed"][k])
            running[k] = 0.0
    _, last_values = forward(policy, obs, env_ids)
    return RolloutShard(
        rollout=ro,
        last_values=last_values,
        scenes=scenes,
        advice_mask=advice_mask,
        teacher_probs=teacher_probs,
        ep_return=ep_return,
        ep_success=ep_success,
        ep_crashed=ep_crashed,
        raw_rewards=raw_rewards,
    )


class RolloutBackend(Protocol):
    """Where a run's rollouts are collected: this process (``LocalRollouts``) or Ray actors
    (``telldrive.rl.ray_backend.RayRollouts``); either gives the same numbers."""

    def collect(
        self, policy: Module, task: RolloutTask, label: Labeler | None = None
    ) -> RolloutShard | None:
        """The rollout of ``task`` (None if the backend's ``stop()`` turned true first)."""
        ...

    def record_fields(self) -> dict[str, Any]:
        """What the backend adds to the iteration's log record."""
        ...

    def close(self) -> None: ...


class LocalRollouts:
    """The local backend: ``collect_rollout`` on a vector env in this process."""

    def __init__(self, envs: Any, n_actions: int, stop: Stop | None = None) -> None:
        self.envs = envs
        self.n_actions = n_actions
        self.stop = stop

    def collect(
        self, policy: Module, task: RolloutTask, label: Labeler | None = None
    ) -> RolloutShard | None:
        return collect_rollout(policy, self.envs, task, self.n_actions, label, self.stop)

    def record_fields(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        self.envs.close()
