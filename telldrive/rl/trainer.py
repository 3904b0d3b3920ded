"""PPO with teacher guidance (LA-PPO) and its ablations: rollout, GAE, update, evaluate, save.

Each iteration resets every env with a seed derived from (run seed, iteration, env), samples each
env's actions from its own generator seeded the same way, and reseeds torch and numpy likewise,
so a run resumed from its last checkpoint gives the same numbers as one that was never
interrupted. The rollout itself is ``telldrive.rl.rollout.collect_rollout``, which the local
backend runs here and the ray backend on Ray actors (telldrive.rl.ray_backend). A rollout's
last step is bootstrapped with V(s_T), so the reset at the iteration boundary is a time-limit
truncation, not a termination.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import shutil
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.distributions import Categorical

from telldrive.driving import action_names
from telldrive.driving.risk import DEFAULT_BETA
from telldrive.evaluation import (
    MAX_BATCH,
    EpisodeTrace,
    policy_chooser,
    run_episodes,
    summarize,
)
from telldrive.rl import losses
from telldrive.rl.buffer import Rollout, TeacherBuffer, compute_gae, minibatches
from telldrive.rl.checkpoint import ObservationSpec, load_checkpoint, run_dir, save_checkpoint
from telldrive.rl.config import TrainConfig
from telldrive.rl.envs import make_vector_env, probe_env
from telldrive.rl.networks import StudentPolicy
from telldrive.rl.reflect import LocalReflector, Reflector
from telldrive.rl.rollout import (
    LocalRollouts,
    RolloutBackend,
    RolloutTask,
    TeacherLabeller,
    derive_seed,
    reset_seeds,
    sampler_seeds,
)
from telldrive.rl.teacher import make_teacher
from telldrive.schemas import ACTIONS, Scene
from telldrive.teachers import RuleTeacher, Teacher
from telldrive.teachers.params import RuleParams

#: what a checkpoint's meta.json records of the evaluation of its own policy ("eval")
EVAL_SCORE_KEYS = ("success_rate", "mean_return", "crash_rate", "episodes", "seed")


@dataclass
class TrainState:
    iteration: int = 0
    global_step: int = 0
    multiplier: float = 1.0
    best_success: float = -1.0
    teacher_requests: int = 0
    teacher_misses: int = 0
    last_eval_step: int = 0
    last_success: float | None = None
    #: With select_every: the step of the last selection, and the best checkpoint's validation
    #: (success rate, mean return), None before the first.
    last_select_step: int = 0
    best_score: list[float] | None = None
    elapsed_s: float = 0.0
    learn_s: float = 0.0
    # The in-process teacher loop (telldrive.rl.reflect.LocalReflector); its memory is the
    # run's memory.sqlite3.
    sigma_scale: float = 1.0
    teacher_params: dict[str, float] = field(default_factory=dict)
    lessons: list[dict[str, Any]] = field(default_factory=list)
    reflect_counts: dict[str, int] = field(default_factory=dict)
    #: the checkpoint's copy of the run's memory (a file next to meta.json)
    memory_snapshot: str | None = None
    #: With hindsight_every: the step of the last hindsight round, and the rounds so far.
    last_hindsight_step: int = 0
    hindsight_rounds: int = 0
    #: With scale_rewards: the running count, mean and variance of the discounted return
    #: (Stable-Baselines3's VecNormalize ret_rms, from its start values)
    return_count: float = 1e-4
    return_mean: float = 0.0
    return_var: float = 1.0

    def as_dict(self) -> dict[str, Any]:
        return copy.deepcopy(self.__dict__)


@dataclass
class Trainer:
    cfg: TrainConfig
    out: Path
    teacher: Teacher | None = None
    progress: bool = True
    state: TrainState = field(default_factory=TrainState)
    #: Model registry to publish every new best checkpoint to (and Redis to announce it on).
    registry: Path | None = None
    redis_url: str | None = None
    #: Publish every new best of the run even when the served version scores higher.
    publish_always: bool = False
    #: Record an evaluation episode (the first evaluation seed) of every new best checkpoint
    #: to ``out/videos/``, keeping the newest ``videos``; 0: none (telldrive.video).
    videos: int = 0
    #: Bearer token for cfg.reflect_url (not part of the config: it is saved with checkpoints).
    reflect_token: str | None = None
    #: Where rollouts run (not part of the config: either backend gives the same numbers):
    #: "local", or "ray" with ``num_workers`` actors sharing the envs (telldrive.rl.ray_backend)
    #: on the cluster at ``ray_address`` (None: $RAY_ADDRESS, an initialized Ray, or a local one).
    backend: str = "local"
    num_workers: int = 1
    ray_address: str | None = None
    #: SIGINT and SIGTERM stop the run after the rollout in hand, with a checkpoint (only in the
    #: main thread; False: the caller stops it with ``request_stop()``)
    handle_signals: bool = True
    _reflector: Any = field(default=None, init=False, repr=False)
    _resumed_from: Path | None = field(default=None, init=False, repr=False)
    #: the latest evaluation (its summary) and the step it evaluated: what a checkpoint of
    #: that very policy records as its score
    _last_eval: tuple[int, dict[str, Any]] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        torch.set_num_threads(1)  # tiny network: threads only add overhead
        probe = probe_env(self.cfg)
        obs_space = probe.observation_space
        assert obs_space.shape is not None
        self.obs_shape: tuple[int, ...] = tuple(obs_space.shape)
        self.names = action_names(probe)
        probe.close()
        self.obs_dim = int(np.prod(self.obs_shape))
        self.spec = ObservationSpec(self.obs_shape, tuple(self.names))
        # Column k of a teacher probability vector is env action k.
        self._perm = [ACTIONS.index(n) for n in self.names]
        torch.manual_seed(self.cfg.seed)
        self.policy = StudentPolicy(
            self.obs_dim,
            len(self.names),
            self.cfg.algo,
            self.cfg.hidden,
            self.cfg.heads,
            self.cfg.critic,
        )
        self.optimizer = torch.optim.Adam(
            self.policy.parameters(), lr=self.cfg.learning_rate, eps=1e-5
        )
        self.teacher_data = TeacherBuffer(self.cfg.teacher_buffer, self.obs_dim, len(self.names))
        #: D_H: the states of the student's own crashes where replay found a correction
        self.hindsight_data = TeacherBuffer(self.cfg.teacher_buffer, self.obs_dim, len(self.names))
        self.state.multiplier = self.cfg.lagrange_init
        self.state.teacher_params = dict(self.cfg.teacher_params)
        if self.cfg.algo == "la-ppo" and self.teacher is None:
            self.teacher = make_teacher(self.cfg)
        self._stop = False
        self._tb: Any = None

    # -- persistence ---------------------------------------------------------------------

    @classmethod
    def resume(
        cls, out: Path, progress: bool = True, teacher: Teacher | None = None, **options: Any
    ) -> Trainer:
        """The run in ``out`` (the run, or one of its checkpoints) from its last checkpoint;
        ``options``: the other constructor options (publishing, videos, the backend)."""
        out = run_dir(out)
        policy, cfg, _, state, extra = load_checkpoint(out / "checkpoints" / "last")
        trainer = cls(cfg, out, teacher=teacher, progress=progress, **options)
        trainer.policy.load_state_dict(policy.state_dict())
        trainer.state = TrainState(**state)
        trainer._load_optimizer(extra)
        trainer._resumed_from = out / "checkpoints" / "last"
        for prefix, buffer in (
            ("teacher", trainer.teacher_data),
            ("hindsight", trainer.hindsight_data),
        ):
            if f"{prefix}.obs" in extra:
                keys = [k for k in ("obs", "probs", "actions", "pos") if f"{prefix}.{k}" in extra]
                buffer.load({k: extra[f"{prefix}.{k}"].numpy() for k in keys})
        return trainer

    def _optimizer_tensors(self) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for i, p in enumerate(self.policy.parameters()):
            st = self.optimizer.state.get(p)
            if st:
                out[f"optim.{i}.exp_avg"] = st["exp_avg"]
                out[f"optim.{i}.exp_avg_sq"] = st["exp_avg_sq"]
                out[f"optim.{i}.step"] = torch.as_tensor(st["step"], dtype=torch.float32).reshape(1)
        return out

    def _load_optimizer(self, extra: dict[str, torch.Tensor]) -> None:
        for i, p in enumerate(self.policy.parameters()):
            if f"optim.{i}.exp_avg" in extra:
                self.optimizer.state[p] = {
                    "step": extra[f"optim.{i}.step"].reshape(()).clone(),
                    "exp_avg": extra[f"optim.{i}.exp_avg"].clone(),
                    "exp_avg_sq": extra[f"optim.{i}.exp_avg_sq"].clone(),
                }

    def save(self, name: str, evaluation: dict[str, Any] | None = None) -> Path:
        """Checkpoint ``name``; its meta.json records ``evaluation`` (a summary of this policy),
        else the evaluation of this step if there was one."""
        directory = self.out / "checkpoints" / name
        if isinstance(self._reflector, LocalReflector):
            # Snapshot first, under a new name; meta.json then names it: a crash in between
            # leaves the previous pair intact.
            self.state.memory_snapshot = self._reflector.snapshot(
                directory, f"memory-{self.state.iteration}.sqlite3"
            )
        tensors = self._optimizer_tensors()
        for prefix, buffer in (("teacher", self.teacher_data), ("hindsight", self.hindsight_data)):
            data = buffer.state()
            if len(data["actions"]):
                tensors.update({f"{prefix}.{k}": torch.as_tensor(v) for k, v in data.items()})
        evaluated = None
        summary = evaluation
        if summary is None and self._last_eval is not None:
            summary = self._last_eval[1] if self._last_eval[0] == self.state.global_step else None
        if summary is not None:
            evaluated = {
                "step": self.state.global_step,
                **{k: summary[k] for k in EVAL_SCORE_KEYS if k in summary},
            }
        saved = save_checkpoint(
            directory, self.policy, self.cfg, self.spec, self.state.as_dict(), tensors, evaluated
        )
        for old in directory.glob("memory-*.sqlite3"):
            if old.name != self.state.memory_snapshot:
                old.unlink()
        return saved

    def _log(self, record: dict[str, Any]) -> None:
        with (self.out / "log.jsonl").open("a") as f:
            f.write(json.dumps(record) + "\n")
        if self._tb is not None:
            step = record["step"]
            for tag, v in tensorboard_scalars(record).items():
                self._tb.add_scalar(tag, v, step)

    # -- the loop ------------------------------------------------------------------------

    def train(self, max_iterations: int | None = None) -> TrainState:
        """Run to the end (or for at most ``max_iterations`` more iterations)."""
        stop_at = self.cfg.iterations
        if max_iterations is not None:
            stop_at = min(stop_at, self.state.iteration + max_iterations)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(self.cfg.model_dump_json(indent=2))
        self._tb = _tensorboard(self.out / "tb")
        # Before the handlers: ray.init installs a SIGTERM handler of its own.
        rollouts = self._make_rollouts()
        signals = (signal.SIGINT, signal.SIGTERM) if self.handle_signals else ()
        previous = {s: signal.signal(s, self._on_signal) for s in signals}
        bar = _bar(self.cfg.steps, self.state.global_step, self.progress)
        self._reflector = _make_reflector(self.cfg, self.reflect_token) or self._local_loop()
        try:
            while self.state.iteration < stop_at and not self._stop:
                t0 = time.perf_counter()
                record = self._iteration(rollouts)
                if record is None:  # interrupted mid-rollout: the last checkpoint stands
                    break
                self.state.elapsed_s += time.perf_counter() - t0
                record["sps"] = self.state.global_step / max(self.state.elapsed_s, 1e-9)
                record["learn_share"] = self.state.learn_s / max(self.state.elapsed_s, 1e-9)
                if isinstance(self._reflector, Reflector):  # what evaluations sent to /reflect
                    record.update(self._reflector.counts())
                record.update(rollouts.record_fields())
                self._log(record)
                self._maybe_evaluate()
                self._maybe_hindsight()
                self._maybe_select()
                self.save("last")
                bar.update(record["steps"])
                bar.set_postfix(
                    sps=f"{record['sps']:.0f}",
                    success="-"
                    if self.state.last_success is None
                    else f"{self.state.last_success:.0%}",
                )
        finally:
            bar.close()
            rollouts.close()
            self._close_reflector()
            if self._tb is not None:
                self._tb.close()
            for s, h in previous.items():
                signal.signal(s, h)
        return self.state

    def _make_rollouts(self) -> RolloutBackend:
        """The rollout backend: ``collect(policy, task, label)`` (None once the run is asked to
        stop) and ``close()``."""
        if self.backend == "ray":
            from telldrive.rl.ray_backend import RayRollouts

            return RayRollouts(
                self.cfg, self.num_workers, self._perm, self.ray_address, stop=self._stopping
            )
        if self.backend != "local":
            raise ValueError(f"unknown backend {self.backend!r}; expected local, ray")
        return LocalRollouts(make_vector_env(self.cfg), len(self.names), self._stopping)

    def _local_loop(self) -> LocalReflector | None:
        """la-ppo's in-process Reflective Evaluator, on the run's own memory file."""
        cfg = self.cfg
        if cfg.algo != "la-ppo" or not cfg.reflect_local:
            return None
        from telldrive.memory import MemoryStore, StoreConfig

        live = self.out / "memory.sqlite3"
        snap = self.state.memory_snapshot
        if self._resumed_from is not None:
            # Resumed: the memory as it was at the checkpoint (or none yet), not as the
            # interrupted process left it.
            for path in (
                live,
                live.with_name(live.name + "-wal"),
                live.with_name(live.name + "-shm"),
            ):
                path.unlink(missing_ok=True)
            if snap is not None:
                shutil.copyfile(self._resumed_from / snap, live)
        store = MemoryStore(
            StoreConfig(db_path=str(live), capacity=cfg.memory_capacity, synchronous="NORMAL")
        ).open()
        reflector = LocalReflector(store, RuleTeacher(), cfg.reflect_per_eval, cfg.reflect_delta)
        if self._in_process_expert():
            self.teacher = self._expert(store, RuleParams(**self.state.teacher_params))
        return reflector

    def _in_process_expert(self) -> bool:
        """The run's teacher is an offline expert of its own (rule or predictive), which reads
        the run's memory and lessons."""
        from telldrive.teachers.predictive import PredictiveTeacher

        return isinstance(self.teacher, (RuleTeacher, PredictiveTeacher))

    def _expert(self, store: Any, params: RuleParams) -> Any:
        """The run's offline expert with ``params``, the run's memory and its kept lessons."""
        texts = [x["text"] for x in self.state.lessons if x["status"] == "kept"]
        rule = RuleTeacher(params=params, memory=store, lessons=texts)
        if self.cfg.teacher != "predictive":
            return rule
        from telldrive.rl.envs import train_env_config
        from telldrive.teachers.predictive import PredictiveTeacher

        return PredictiveTeacher(
            env_config=train_env_config(self.cfg), fallback=rule, params=params, memory=store
        )

    def _remember(self, shard: Any) -> None:
        """New scenes of a guided rollout into the run's memory, with the action taken and its
        outcome: every step that ended an episode, and evenly spaced others, at most
        ``memory_writes`` in all. Near-duplicates update a record; capacity evicts."""
        from telldrive.driving.risk import omega
        from telldrive.driving.scene import scene_features
        from telldrive.driving.text import describe_scene
        from telldrive.schemas import MemoryCreate

        cfg, st, ro = self.cfg, self.state, shard.rollout
        raw = shard.raw_rewards
        cells = [(t, e) for t, col in enumerate(shard.scenes) for e, x in enumerate(col) if x]
        ends = [c for c in cells if ro.dones[c]]
        rest = [c for c in cells if not ro.dones[c]]
        room = max(cfg.memory_writes - len(ends), 0)
        chosen = ends[: cfg.memory_writes] + rest[:: max(len(rest) // max(room, 1), 1)][:room]
        records = []
        for t, e in sorted(chosen):
            scene = Scene.model_validate_json(shard.scenes[t][e])
            crashed = bool(
                shard.ep_crashed is not None and ro.dones[t, e] and shard.ep_crashed[t, e] == 1
            )
            tau = math.inf if scene.tau_min is None else scene.tau_min
            action = self.names[int(ro.actions[t, e])]
            records.append(
                MemoryCreate(
                    scenario=cfg.scenario,
                    z=scene_features(scene).tolist(),
                    scene_text=describe_scene(scene),
                    action=action,
                    reasoning=f"{action} in training" + (", then a crash" if crashed else ""),
                    reward=float(raw[t, e]),  # the env's: no scale, no timeout bootstrap
                    crashed=crashed,
                    omega=omega(tau, crashed, DEFAULT_BETA),
                    source="episode",
                    episode=st.global_step,
                )
            )
        if records:
            self._reflector.store.add(records)
            st.reflect_counts["memory_scenes"] = st.reflect_counts.get("memory_scenes", 0) + len(
                records
            )

    def _reflect_locally(self, reflector: LocalReflector) -> None:
        cfg, st = self.cfg, self.state
        teacher = self.teacher if self._in_process_expert() else None
        out = reflector.reflect(st.global_step, teacher)
        if out.corrections:  # Delta Policy: the corrected pairs join D_T
            obs = np.stack([np.asarray(o, np.float32).reshape(-1) for o, _ in out.corrections])
            idx = np.array([self.names.index(a) for _, a in out.corrections])  # type: ignore[arg-type]
            self.teacher_data.add(obs, np.eye(len(self.names), dtype=np.float32)[idx], idx)
        for _ in range(out.student_lessons):  # Delta Constraint on the student
            st.sigma_scale = max(st.sigma_scale * cfg.reflect_sigma_factor, 0.25)
        kept = None
        # Delta Constraint on the teacher: only while it still labels, and validated first.
        if teacher is not None and out.proposals and st.global_step < cfg.teacher_steps:
            kept = self._try_lesson(teacher, reflector.store, out.proposals)
        counts = st.reflect_counts
        for key, n in (
            ("reflect_flagged", out.flagged),
            ("reflect_memory", out.memory_records),
            ("reflect_corrections", len(out.corrections)),
            ("reflect_student_lessons", out.student_lessons),
        ):
            counts[key] = counts.get(key, 0) + n
        if out.flagged:
            self._log(
                {
                    "type": "reflect_local",
                    "step": st.global_step,
                    **counts,
                    "sigma_scale": st.sigma_scale,
                    "teacher_lesson": kept,
                }
            )

    def _try_lesson(
        self, teacher: Any, store: Any, proposals: list[tuple[str, int, str]]
    ) -> str | None:
        """The most voted proposal, kept when the teacher does better with it on the validation
        seeds (paired), rolled back otherwise; returns its status."""
        from telldrive.teachers.loop import candidate_lessons, drive, paired

        cfg, st = self.cfg, self.state
        rolled_back = [x["lesson"] for x in st.lessons if x["status"] == "rolled_back"]
        found = candidate_lessons(
            cfg.scenario,
            [(*p, st.global_step) for p in proposals],
            teacher.params,
            rolled_back,
            len(st.lessons),
            len(proposals),
        )
        if not found:
            return None
        lesson = found[0]
        seeds = range(
            cfg.reflect_validation_seed,
            cfg.reflect_validation_seed + cfg.reflect_validation_episodes,
        )
        before = drive(teacher, cfg.scenario, seeds, cfg.env_config)
        candidate = self._expert(store, lesson.apply(teacher.params))
        after = drive(candidate, cfg.scenario, seeds, cfg.env_config)
        diff, ci = paired(after, before)
        status = "kept" if diff > 0 else "rolled_back"
        st.lessons.append(
            {
                "version": len(st.lessons) + 1,
                "step": st.global_step,
                "text": lesson.text(),
                "lesson": lesson.model_dump(),
                "status": status,
                "paired_diff": diff,
                "ci95": list(ci),
            }
        )
        if status == "kept":
            st.teacher_params = lesson.apply(teacher.params).model_dump(exclude_defaults=True)
            self.teacher = self._expert(store, lesson.apply(teacher.params))
        return status

    def _close_reflector(self) -> None:
        """Let the last reflections go out (bounded wait), then log what was sent in total."""
        reflector, self._reflector = self._reflector, None
        if reflector is None:
            return
        if isinstance(reflector, LocalReflector):
            reflector.store.close()
            return
        reflector.close(self.cfg.reflect_timeout_s)
        record = {"type": "reflect", "step": self.state.global_step, **reflector.counts()}
        if reflector.last_error:
            record["last_error"] = reflector.last_error
        with contextlib.suppress(OSError):
            self._log(record)

    def request_stop(self) -> None:
        """Stop after the rollout in hand (a rollout cut short is dropped): the last
        checkpoint stands and the run resumes from it."""
        self._stop = True

    def _stopping(self) -> bool:
        return self._stop

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.request_stop()

    def _iteration(self, rollouts: RolloutBackend) -> dict[str, Any] | None:
        cfg, st = self.cfg, self.state
        it = st.iteration
        torch.manual_seed(derive_seed(cfg.seed, it, 1))
        rng = np.random.default_rng(derive_seed(cfg.seed, it, 2))
        steps_left = cfg.steps - st.global_step
        T = min(cfg.steps_per_env, max(-(-steps_left // cfg.num_envs), 1))
        guided = cfg.algo == "la-ppo" and st.global_step < cfg.teacher_steps
        guide_p = cfg.guide_prob * max(1.0 - st.global_step / max(cfg.teacher_steps, 1), 0.0)
        env_ids = range(cfg.num_envs)
        task = RolloutTask(
            steps=T,
            reset_seeds=reset_seeds(cfg.seed, it, env_ids),
            sampler_seeds=sampler_seeds(cfg.seed, it, env_ids),
            guided=guided,
            guide_prob=guide_p,
            gamma=cfg.timeout_gamma,
            reward_scale=self._reward_scale(),
        )
        labeller = TeacherLabeller(self._teacher, cfg.advice_deadline, self._perm)
        shard = rollouts.collect(self.policy, task, labeller.column)
        if shard is None:  # stopped mid-rollout
            return None
        # a Ray worker's step-wise labels (its own teacher); this process's come below
        st.teacher_requests += shard.teacher_requests
        st.teacher_misses += shard.teacher_misses
        ro, scenes = shard.rollout, shard.scenes
        advice_mask, teacher_probs = shard.advice_mask, shard.teacher_probs
        ep_returns, ep_success = shard.episodes()
        last_values = shard.last_values
        steps = T * cfg.num_envs
        if guided and guide_p == 0:
            labeller.rollout(scenes, advice_mask, teacher_probs)
        st.teacher_requests += labeller.requests
        st.teacher_misses += labeller.misses
        if isinstance(self._reflector, LocalReflector) and scenes:
            self._remember(shard)
        if advice_mask.any():
            idx = np.flatnonzero(advice_mask.reshape(-1))
            self.teacher_data.add(
                ro.obs.reshape(T * cfg.num_envs, -1)[idx],
                teacher_probs.reshape(-1, len(self.names))[idx],
                teacher_probs.reshape(-1, len(self.names))[idx].argmax(-1),
            )
        scale = task.reward_scale
        if cfg.scale_rewards:
            self._update_return_stats(shard.raw_rewards, ro.dones)
        adv, returns = compute_gae(
            ro.rewards, ro.values, ro.dones, last_values, cfg.gamma, cfg.gae_lambda
        )
        t_learn = time.perf_counter()
        metrics = self._update(ro, adv, returns, rng)
        st.learn_s += time.perf_counter() - t_learn
        st.global_step += steps
        st.iteration += 1
        return {
            "type": "train",
            "step": st.global_step,
            "iteration": st.iteration,
            "steps": steps,
            "episodes": len(ep_returns),
            "ep_return": float(np.mean(ep_returns)) if ep_returns else None,
            "ep_success": float(np.mean(ep_success)) if ep_success else None,
            "teacher_coverage": float(advice_mask.mean()) if guided else 0.0,
            "teacher_misses": st.teacher_misses,
            "guide_prob": guide_p,
            "sigma": cfg.sigma(st.global_step) * st.sigma_scale,
            "lagrange_multiplier": st.multiplier,
            "clip_range": cfg.clip(st.global_step - steps),
            "learning_rate": cfg.lr(st.global_step - steps),
            **({"reward_scale": scale} if cfg.scale_rewards else {}),
            **metrics,
        }

    def _reward_scale(self) -> float:
        """With scale_rewards, the std of the discounted return so far: rewards divided by it
        give value targets of about unit scale (VecNormalize's norm_reward); else 1."""
        if not self.cfg.scale_rewards:
            return 1.0
        return math.sqrt(self.state.return_var + 1e-8)

    def _update_return_stats(self, rewards: np.ndarray, dones: np.ndarray) -> None:
        """Add this rollout's discounted returns (per env, restarted after each episode's end
        and at the rollout's start, where every env is reset) to the running statistics."""
        st, gamma = self.state, self.cfg.gamma
        ret = np.zeros(rewards.shape[1], np.float64)
        seen = np.empty(rewards.shape, np.float64)
        for t in range(rewards.shape[0]):
            ret = ret * gamma + rewards[t]
            seen[t] = ret
            ret[dones[t] > 0] = 0.0
        st.return_count, st.return_mean, st.return_var = combine_moments(
            (st.return_count, st.return_mean, st.return_var),
            (float(seen.size), float(seen.mean()), float(seen.var())),
        )

    # -- teacher -------------------------------------------------------------------------

    def _teacher(self) -> Teacher:
        assert self.teacher is not None, "only la-ppo asks a teacher"
        return self.teacher

    # -- update --------------------------------------------------------------------------

    def _update(
        self, ro: Rollout, adv: np.ndarray, returns: np.ndarray, rng: np.random.Generator
    ) -> dict[str, float]:
        return ppo_update(
            self.policy, self.optimizer, self.cfg, self.state, self.teacher_data, ro, adv,
            returns, rng, self.hindsight_data,
        )  # fmt: skip

    # -- evaluation ----------------------------------------------------------------------

    def _maybe_evaluate(self) -> None:
        st, cfg = self.state, self.cfg
        due = st.global_step - st.last_eval_step >= cfg.eval_every
        if not (due or st.iteration >= cfg.iterations):
            return
        st.last_eval_step = st.global_step
        reflector = self._reflector
        if reflector is not None:
            reflector.begin_evaluation()
        summary = evaluate_policy(
            self.policy,
            cfg,
            cfg.eval_episodes,
            cfg.eval_seed,
            on_episode=reflector.offer if reflector is not None else None,
        )
        st.last_success = summary["success_rate"]
        self._last_eval = (st.global_step, summary)
        self._log({"type": "eval", "step": st.global_step, **summary})
        if isinstance(reflector, LocalReflector):
            self._reflect_locally(reflector)
        if not cfg.select_every and summary["success_rate"] > st.best_success:
            st.best_success = summary["success_rate"]
            self._new_best(summary)

    def _maybe_hindsight(self) -> None:
        """With ``hindsight_every``: the greedy student drives ``hindsight_episodes`` new
        episodes (seeds never used before in the run, never the test's), and the corrections
        that replaying its crashes finds join D_H (``telldrive.rl.reflect.hindsight_corrections``).
        The rounds change nothing else: their episodes are not evaluations, nor reflected on."""
        from telldrive.rl.reflect import hindsight_corrections

        st, cfg = self.state, self.cfg
        if not cfg.hindsight_every or st.global_step - st.last_hindsight_step < cfg.hindsight_every:
            return
        st.last_hindsight_step = st.global_step
        seed = cfg.hindsight_seed + st.hindsight_rounds * cfg.hindsight_episodes
        st.hindsight_rounds += 1
        t0 = time.perf_counter()
        traces: list[EpisodeTrace] = []
        summary = evaluate_policy(
            self.policy, cfg, cfg.hindsight_episodes, seed, on_episode=traces.append
        )
        found = hindsight_corrections(cfg.scenario, cfg.env_config, traces, cfg.hindsight_nodes)
        if found.corrections:
            obs = np.stack([np.asarray(o, np.float32).reshape(-1) for o, _ in found.corrections])
            idx = np.array([self.names.index(a) for _, a in found.corrections])  # type: ignore[arg-type]
            self.hindsight_data.add(obs, np.eye(len(self.names), dtype=np.float32)[idx], idx)
        counts = st.reflect_counts
        for key, n in (
            ("hindsight_episodes", found.episodes),
            ("hindsight_crashes", found.crashes),
            ("hindsight_corrections", len(found.corrections)),
        ):
            counts[key] = counts.get(key, 0) + n
        self._log(
            {
                "type": "hindsight",
                "step": st.global_step,
                "seed": seed,
                "success_rate": summary["success_rate"],
                "episodes": found.episodes,
                "crashes": found.crashes,
                "corrections": len(found.corrections),
                "corrected_to": sorted(a for _, a in found.corrections),
                "nodes": found.nodes,
                "hindsight_set": self.hindsight_data.size,
                "seconds": round(time.perf_counter() - t0, 3),
            }
        )

    def _maybe_select(self) -> None:
        """With ``select_every``: the greedy policy on the validation episodes, which pick the
        best checkpoint (they are not offered to reflection, and change no training number)."""
        st, cfg = self.state, self.cfg
        if not cfg.select_every:
            return
        due = st.global_step - st.last_select_step >= cfg.select_every
        if not (due or st.iteration >= cfg.iterations):
            return
        st.last_select_step = st.global_step
        summary = evaluate_policy(self.policy, cfg, cfg.select_episodes, cfg.select_seed)
        self._log({"type": "select", "step": st.global_step, **summary})
        score = [summary["success_rate"], summary["mean_return"]]
        if st.best_score is None or score > st.best_score:
            st.best_score, st.best_success = score, summary["success_rate"]
            self._new_best(summary)

    def _new_best(self, summary: dict[str, Any]) -> None:
        """Checkpoint ``best`` (scored by ``summary``), published and recorded when asked."""
        best = self.save("best", summary)
        if self.registry is not None:
            self._publish(best, summary)
        if self.videos > 0:
            self._record_best()

    def _record_best(self) -> None:
        """A video of the new best policy on the first evaluation seed (the episode the
        evaluation just drove: rendering does not change the simulation); a failure to write
        it is logged, never fatal."""
        from telldrive.evaluation import Recording
        from telldrive.video import VideoError, prune

        st, cfg = self.state, self.cfg
        directory = self.out / "videos"
        try:
            rec = Recording(directory, f"best-step{st.global_step:08d}")
            (result,) = run_episodes(
                cfg.scenario,
                policy_chooser(self.policy),
                1,
                cfg.eval_seed,
                cfg.env_config,
                record=rec,
            )
            prune(directory, self.videos)
        except (VideoError, OSError) as exc:
            self._log({"type": "video_failed", "step": st.global_step, "error": str(exc)})
            return
        self._log(
            {
                "type": "video",
                "step": st.global_step,
                "path": str(rec.written[0].relative_to(self.out)),
                "success": result.success,
            }
        )

    def _publish(self, best: Path, summary: dict[str, Any]) -> None:
        """Publish a new best unless the served version scores better (``publish_always``)."""
        from telldrive import registry

        assert self.registry is not None
        st, scenario = self.state, self.cfg.scenario
        score = registry.Score(summary["success_rate"], summary["mean_return"])
        record: dict[str, Any] = {"type": "publish", "step": st.global_step}
        try:
            pointer = registry.publish(
                best,
                self.registry,
                scenario,
                self.redis_url,
                score=score,
                only_if_better=not self.publish_always,
            )
        except registry.NotBetter as exc:
            record.update(type="publish_skipped", served_version=exc.served.version)
            record["reason"] = str(exc)
            self._log(record)
            return
        except registry.AnnounceError as exc:  # published; the students reload later
            pointer = exc.pointer
            record["warning"] = str(exc)
        self._log({**record, "version": pointer.version, **score.as_dict()})


def combine_moments(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(count, mean, variance) of two samples together, from each one's (Chan et al.'s
    parallel update, as Stable-Baselines3's RunningMeanStd)."""
    n_a, mean_a, var_a = a
    n_b, mean_b, var_b = b
    n = n_a + n_b
    delta = mean_b - mean_a
    mean = mean_a + delta * n_b / n
    m2 = var_a * n_a + var_b * n_b + delta**2 * n_a * n_b / n
    return n, mean, m2 / n


def ppo_update(
    policy: StudentPolicy,
    optimizer: torch.optim.Optimizer,
    cfg: TrainConfig,
    st: TrainState,
    teacher_data: TeacherBuffer,
    ro: Rollout,
    adv: np.ndarray,
    returns: np.ndarray,
    rng: np.random.Generator,
    hindsight_data: TeacherBuffer | None = None,
) -> dict[str, float]:
    """One PPO update on a rollout, in the paper's order: for each epoch and minibatch, the
    clipped policy loss, the value loss and the entropy bonus; la-ppo's Q_hat_T loss; while
    the teacher-labelled buffer D_T holds states, the KL to the teacher weighted by the
    Lagrange multiplier and the distillation loss of pi_hat_T, with dual ascent on the
    multiplier after every minibatch (``st.multiplier``); while ``hindsight_data`` (D_H) holds
    states, -log pi(a_H|s) on a minibatch of them, weighted by ``hindsight_coef``. Returns the
    mean of each term."""
    clip = cfg.clip(st.global_step)
    for group in optimizer.param_groups:
        group["lr"] = cfg.lr(st.global_step)
    sigma = cfg.sigma(st.global_step) * st.sigma_scale
    use_teacher = cfg.algo == "la-ppo" and teacher_data.size > 0
    use_hindsight = hindsight_data is not None and hindsight_data.size > 0
    sums: dict[str, float] = {}
    n = 0
    kl_values: list[float] = []
    epochs_done = 0
    stopped = False
    for _ in range(cfg.epochs):
        for mb in minibatches(ro, adv, returns, cfg.batch_size, rng):
            out = policy(mb.obs)
            dist = Categorical(logits=out.logits)
            new_logp = dist.log_prob(mb.actions)
            a = mb.advantages
            if a.numel() > 1:
                a = (a - a.mean()) / (a.std() + 1e-8)
            pl = losses.ppo_policy_loss(new_logp, mb.logp, a, clip)
            if cfg.target_kl is not None and pl.approx_kl.item() > 1.5 * cfg.target_kl:
                stopped = True  # SB3's early stop: this minibatch takes no step
                break
            v_loss = losses.value_loss(out.value, mb.returns)
            entropy = dist.entropy().mean()
            loss = pl.pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
            terms = {
                "pg_loss": pl.pg_loss.item(),
                "value_loss": v_loss.item(),
                "entropy": entropy.item(),
                "approx_kl": pl.approx_kl.item(),
                "clipfrac": pl.clipfrac.item(),
            }
            if out.teacher_q is not None:
                q_taken = out.teacher_q.gather(1, mb.actions[:, None]).squeeze(1)
                q_loss = losses.value_loss(q_taken, mb.returns)
                loss = loss + cfg.qhat_coef * q_loss
                terms["qhat_loss"] = q_loss.item()
            if out.alpha_teacher is not None:
                terms["alpha_teacher"] = out.alpha_teacher.mean().item()
            if use_teacher:
                t_obs, t_probs, t_act = teacher_data.sample(cfg.batch_size, rng)
                t_out = policy(t_obs)
                kl = losses.kl_to_teacher(t_out.logits, t_probs)
                assert t_out.teacher_logits is not None
                distill = losses.distillation_loss(t_out.teacher_logits, t_act)
                loss = loss + st.multiplier * kl + cfg.distill_coef * distill
                kl_values.append(kl.item())
                # Dual ascent after every minibatch: the constraint bites within an update.
                st.multiplier = losses.lagrange_update(
                    st.multiplier, kl_values[-1], sigma, cfg.lagrange_lr
                )
                terms["kl_to_teacher"] = kl.item()
                terms["distill_loss"] = distill.item()
            if use_hindsight:
                assert hindsight_data is not None
                h_obs, _, h_act = hindsight_data.sample(cfg.batch_size, rng)
                h_loss = torch.nn.functional.cross_entropy(policy(h_obs).logits, h_act)
                loss = loss + cfg.hindsight_coef * h_loss
                terms["hindsight_loss"] = h_loss.item()
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            optimizer.step()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
        if stopped:
            break
        epochs_done += 1
    metrics = {k: v / max(n, 1) for k, v in sums.items()}
    metrics["epochs_done"] = float(epochs_done)  # fewer than cfg.epochs: target_kl stopped it
    var = float(np.var(returns))
    metrics["explained_variance"] = (
        float(1 - np.var(returns - ro.values) / var) if var > 1e-8 else 0.0
    )
    return metrics


def evaluate_policy(
    policy: StudentPolicy,
    cfg: TrainConfig,
    episodes: int,
    seed: int,
    on_episode: Callable[[EpisodeTrace], Any] | None = None,
) -> dict[str, Any]:
    """The greedy policy over ``episodes`` (seeds ``seed + k``), batched: the same episodes as
    one by one (``telldrive.evaluation.run_episodes`` with ``batch``)."""
    chooser = policy_chooser(policy)
    results = list(
        run_episodes(
            cfg.scenario, chooser, episodes, seed, cfg.env_config, on_episode, batch=MAX_BATCH
        )
    )
    return summarize(cfg.scenario, cfg.algo, seed, results).as_dict()


def _make_reflector(cfg: TrainConfig, token: str | None) -> Any:
    if not cfg.reflect_url:
        return None
    from telldrive.rl.reflect import Reflector

    return Reflector(
        cfg.reflect_url,
        token,
        per_eval=cfg.reflect_per_eval,
        delta=cfg.reflect_delta,
        timeout_s=cfg.reflect_timeout_s,
    )


def _bar(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", disable=not enabled, dynamic_ncols=True)


#: Stable-Baselines3's TensorBoard tags for the log keys that have one (its PPO logger);
#: every other number goes under ``<record type>/<key>``.
SB3_TAGS = {
    ("train", "ep_return"): "rollout/ep_rew_mean",
    ("train", "ep_success"): "rollout/success_rate",
    ("train", "pg_loss"): "train/policy_gradient_loss",
    ("train", "value_loss"): "train/value_loss",
    ("train", "approx_kl"): "train/approx_kl",
    ("train", "clipfrac"): "train/clip_fraction",
    ("train", "explained_variance"): "train/explained_variance",
    ("train", "clip_range"): "train/clip_range",
    ("train", "learning_rate"): "train/learning_rate",
    ("train", "sps"): "time/fps",
    ("eval", "mean_return"): "eval/mean_reward",
    ("eval", "success_rate"): "eval/success_rate",
}


def tensorboard_scalars(record: dict[str, Any]) -> dict[str, float]:
    """The TensorBoard scalars of one log record: SB3's tag where it has one (``SB3_TAGS``;
    SB3's ``train/entropy_loss`` is minus the entropy), else ``<type>/<key>``."""
    kind = record.get("type")
    out: dict[str, float] = {}
    for k, v in record.items():
        if k == "step" or isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if not math.isfinite(v):
            continue
        if kind == "train" and k == "entropy":
            out["train/entropy_loss"] = -float(v)
        out[SB3_TAGS.get((str(kind), k), f"{kind}/{k}")] = float(v)
    return out


_warned_tensorboard = False


def _tensorboard(path: Path) -> Any:
    global _warned_tensorboard
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: the JSONL log has everything
        if not _warned_tensorboard:
            print(
                "note: TensorBoard scalars are off (pip install 'telldrive[tensorboard]'); "
                "log.jsonl has every number",
                file=sys.stderr,
            )
            _warned_tensorboard = True
        return None
    return SummaryWriter(str(path))
