"""One typed, frozen config for a training run; the paper's hyperparameter table is the default."""

from __future__ import annotations

from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from telldrive.names import Algo, ScenarioName, TeacherName

ALGOS: tuple[Algo, ...] = ("la-ppo", "a-ppo", "v-ppo")
TEACHERS: tuple[TeacherName, ...] = get_args(TeacherName)
Critic = Literal["shared", "separate"]


class TrainConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: ScenarioName = Field(description="intersection, merge or highway")
    algo: Algo = Field(default="la-ppo", description="la-ppo (ours), a-ppo, v-ppo")
    teacher: TeacherName = Field(
        default="rule",
        description="teacher for la-ppo: rule (in-process expert), predictive (in-process, "
        "simulates each Scene forward; about 0.3 s per state on the intersection), remote (the "
        "teacher service's queue) or llm (an OpenAI-compatible endpoint, in-process)",
    )
    llm_base_url: str | None = Field(
        default=None,
        description="teacher llm: the endpoint's base URL (default: $TELLDRIVE_LLM_BASE_URL); "
        "its key is read from $TELLDRIVE_LLM_API_KEY or $OPENAI_API_KEY, never stored",
    )
    llm_model: str | None = Field(
        default=None, description="teacher llm: the model (default: $TELLDRIVE_LLM_MODEL)"
    )
    llm_prompt: str | None = Field(
        default=None,
        description="teacher llm: the prompt version, v1 or small (default: "
        "$TELLDRIVE_LLM_PROMPT, else v1)",
    )
    llm_max_tokens: int | None = Field(
        default=None, ge=16, description="teacher llm: max_tokens (default: 600)"
    )
    teacher_redis_url: str | None = Field(
        default=None, description="remote teacher: Redis of the teacher service's queue"
    )
    steps: int = Field(default=100_000, ge=1, description="total env steps (paper: >= 1e5)")
    seed: int = Field(default=0, description="seeds torch, numpy, envs")
    num_envs: int = Field(
        default=16,
        ge=1,
        le=64,
        description="parallel envs (telldrive.rl.vecenv.VectorEnv; simulated in batches unless "
        "env_config sets simulation)",
    )
    env_config: dict[str, Any] = Field(default_factory=dict, description="env overrides")
    # PPO (paper, Implementation Details)
    learning_rate: float = Field(default=5e-4, gt=0, description="Adam step size")
    lr_schedule: Literal["constant", "linear"] = Field(
        default="constant",
        description="constant: learning_rate throughout; linear: decayed to 0 over the run, "
        "as the clip range is (Stable-Baselines3 zoo's linear schedule)",
    )
    gamma: float = Field(default=0.99, gt=0, le=1, description="discount")
    gae_lambda: float = Field(default=0.95, ge=0, le=1, description="GAE lambda")
    bootstrap_timeouts: bool = Field(
        default=True,
        description="bootstrap a time-limit truncation with V(final_obs); false: a timeout "
        "ends the return as a termination does (waiting out the episode earns nothing more)",
    )
    scale_rewards: bool = Field(
        default=False,
        description="divide the rewards PPO learns from by the running std of the discounted "
        "return, clipped to +-10 (Stable-Baselines3's VecNormalize norm_reward): value targets "
        "of about unit scale instead of -5 for a crash against ~1 per step; logged as "
        "reward_scale. Evaluations and logged episode returns keep the env's rewards",
    )
    clip_range: float = Field(default=0.2, gt=0, description="initial clip, decays linearly")
    rollout_steps: int = Field(default=1600, ge=2, description="steps per rollout, all envs")
    batch_size: int = Field(default=128, ge=1, description="minibatch size")
    epochs: int = Field(default=10, ge=1, description="passes over each rollout")
    target_kl: float | None = Field(
        default=None,
        gt=0,
        description="stop an update's epochs at the first minibatch whose approx_kl exceeds "
        "1.5 x target_kl, before its step (Stable-Baselines3's PPO target_kl); unset: every "
        "epoch runs (the paper's 10)",
    )
    ent_coef: float = Field(default=0.01, ge=0, description="entropy bonus")
    vf_coef: float = Field(default=0.5, ge=0, description="value loss weight")
    max_grad_norm: float = Field(default=0.5, gt=0, description="gradient clipping")
    hidden: int = Field(default=128, ge=8, description="encoder width (MLP hidden x hidden)")
    heads: int = Field(default=2, ge=1, description="attention heads, each `hidden` wide")
    critic: Critic = Field(
        default="shared",
        description="shared: V(s) is a head on the policy's representation; separate: V(s) "
        "has an MLP of its own (hidden x hidden), as in Stable-Baselines3's PPO",
    )
    # Teacher guidance (la-ppo)
    teacher_fraction: float = Field(
        default=0.1, ge=0, le=1, description="share of steps whose states the teacher labels"
    )
    sigma_start: float = Field(default=0.05, gt=0, description="KL bound while the teacher guides")
    sigma_end: float = Field(default=1.0, gt=0, description="KL bound once fully relaxed")
    relax_until: float = Field(
        default=0.5, ge=0, le=1, description="share of steps by which sigma reaches sigma_end"
    )
    lagrange_lr: float = Field(
        default=0.01, gt=0, description="dual ascent step of the multiplier, per minibatch"
    )
    lagrange_init: float = Field(default=1.0, ge=0, description="initial KL multiplier")
    distill_coef: float = Field(default=1.0, ge=0, description="weight of -log pi_hat_T(a_T|s)")
    qhat_coef: float = Field(default=0.5, ge=0, description="weight of the Q_hat_T regression")
    guide_prob: float = Field(
        default=0.0, ge=0, le=1, description="start probability of acting on the teacher's advice"
    )
    advice_deadline_s: float = Field(
        default=30.0,
        gt=0,
        description="wait for a rollout's advice from a remote or llm teacher (the in-process "
        "rule and predictive teachers are always waited for: a run does not depend on how fast "
        "the machine is)",
    )
    teacher_buffer: int = Field(default=20_000, ge=1, description="teacher-labelled states kept")
    # Evaluation and checkpoints
    eval_every: int = Field(default=500, ge=1, description="env steps between evaluations")
    eval_episodes: int = Field(default=5, ge=1, description="episodes per evaluation")
    eval_seed: int = Field(default=10_000, description="eval episodes use eval_seed + k")
    select_every: int = Field(
        default=0,
        ge=0,
        description="env steps between evaluations on select_episodes validation episodes, "
        "which choose the best checkpoint (and are never reflected on); 0: the best is the "
        "best of the evaluations",
    )
    select_episodes: int = Field(
        default=100, ge=1, description="validation episodes per selection (select_every)"
    )
    select_seed: int = Field(default=30_000, description="validation episodes use select_seed + k")
    # Reflection: flagged evaluation episodes to the teacher service (telldrive.rl.reflect)
    reflect_url: str | None = Field(
        default=None, description="teacher service whose POST /reflect gets flagged episodes"
    )
    reflect_per_eval: int = Field(
        default=2, ge=0, description="flagged evaluation episodes sent per evaluation at most"
    )
    reflect_delta: float = Field(
        default=1.0, gt=0, description="flag an episode when it crashed or max Omega >= this"
    )
    reflect_timeout_s: float = Field(
        default=10.0, gt=0, description="per POST /reflect, and the wait for the last at the end"
    )

    reflect_local: bool = Field(
        default=True,
        description="la-ppo without reflect_url: reflect on flagged evaluation episodes "
        "in-process (memory, corrections into D_T, teacher parameters, sigma)",
    )
    teacher_params: dict[str, float] = Field(
        default_factory=dict,
        description="la-ppo with the rule or the predictive teacher: its starting parameters "
        '(RuleParams fields, e.g. {"buffer_s": 0.0} or {"predict_margin_m": 0.5}; a teacher '
        "loop's learned setting); unset fields "
        "keep their defaults, and in-process reflection's lessons change them from there",
    )
    reflect_validation_episodes: int = Field(
        default=20, ge=1, description="seeds a teacher-parameter lesson is validated on"
    )
    reflect_validation_seed: int = Field(
        default=20_000, description="validation episodes use reflect_validation_seed + k"
    )
    memory_capacity: int = Field(
        default=200,
        ge=0,
        description="records the run's memory keeps (least used evicted first); 0: unlimited",
    )
    memory_writes: int = Field(
        default=16,
        ge=0,
        description="new scenes of each guided rollout written to the run's memory, with the "
        "action taken and its outcome (every episode end first)",
    )
    hindsight_every: int = Field(
        default=0,
        ge=0,
        description="la-ppo: env steps between hindsight rounds (a round runs after the first "
        "update at least this many steps after the last one). In each, the greedy student "
        "drives hindsight_episodes new episodes; each crash is replayed, and the action at its "
        "decisive step after which an arrival was still found (telldrive.teachers.hindsight) "
        "joins the corrected set D_H, which the student is trained to follow. 0: off",
    )
    hindsight_episodes: int = Field(default=16, ge=1, description="episodes per hindsight round")
    hindsight_seed: int = Field(
        default=60_000,
        description="hindsight round r drives seeds hindsight_seed + r * hindsight_episodes + k",
    )
    hindsight_nodes: int = Field(
        default=200, ge=1, description="simulated decisions per crashed episode's replay search"
    )
    hindsight_coef: float = Field(
        default=1.0, ge=0, description="weight of -log pi(a_H|s) on the corrected states D_H"
    )
    reflect_sigma_factor: float = Field(
        default=0.8,
        gt=0,
        le=1,
        description="sigma's scale per lesson that names the student (never below 0.25)",
    )

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        if self.algo == "la-ppo" and self.teacher == "remote" and not self.teacher_redis_url:
            raise ValueError("teacher_redis_url: the remote teacher needs the queue's Redis URL")
        if self.hindsight_every and self.algo != "la-ppo":
            raise ValueError(
                "hindsight_every: hindsight corrections are la-ppo's (its Reflective "
                f"Evaluator), not {self.algo}'s"
            )
        if self.teacher_params:
            if self.algo != "la-ppo" or self.teacher not in ("rule", "predictive"):
                raise ValueError(
                    "teacher_params: the offline experts' parameters guide la-ppo with teacher "
                    f"rule or predictive, not {self.algo} with teacher {self.teacher}"
                )
            from telldrive.teachers.params import InvalidLesson, RuleParams

            try:
                RuleParams().changed(**self.teacher_params)
            except InvalidLesson as exc:
                raise ValueError(f"teacher_params.{exc}") from None
        if self.rollout_steps < self.num_envs:
            raise ValueError("rollout_steps must be >= num_envs")
        used = self.used_seeds()
        # checkpoint selection and hindsight rounds need episodes of their own
        for own, what in (("select_seed", "validation"), ("hindsight_seed", "hindsight")):
            chosen = used.pop(own, None)
            for name, seen in used.items():
                if chosen is not None and seen.start < chosen.stop and chosen.start < seen.stop:
                    raise ValueError(
                        f"{own}: {what} seeds {chosen.start}-{chosen.stop - 1} overlap "
                        f"{name}'s {seen.start}-{seen.stop - 1}"
                    )
        if self.llm_prompt is not None:
            from telldrive.names import prompt_versions

            if self.llm_prompt not in prompt_versions():
                raise ValueError(
                    f"llm_prompt: unknown prompt version {self.llm_prompt!r}; expected "
                    + ", ".join(prompt_versions())
                )
        return self

    def used_seeds(self) -> dict[str, range]:
        """The episode seeds the run evaluates, validates its lessons and (with select_every)
        selects its best checkpoint on, by the field that sets them: test seeds must avoid them."""
        used = {
            "eval_seed": range(self.eval_seed, self.eval_seed + self.eval_episodes),
            "reflect_validation_seed": range(
                self.reflect_validation_seed,
                self.reflect_validation_seed + self.reflect_validation_episodes,
            ),
        }
        if self.hindsight_every:
            rounds = self.steps // self.hindsight_every + 1
            used["hindsight_seed"] = range(
                self.hindsight_seed, self.hindsight_seed + rounds * self.hindsight_episodes
            )
        if self.select_every:
            used["select_seed"] = range(self.select_seed, self.select_seed + self.select_episodes)
        return used

    def seeds_overlapping(self, tests: range) -> tuple[str, range] | None:
        """The first of ``used_seeds()`` that shares a seed with ``tests`` (a test set must
        share none), as (field, its seeds); None when the test set is clean."""
        for name, seen in self.used_seeds().items():
            if seen.start < tests.stop and tests.start < seen.stop:
                return name, seen
        return None

    @property
    def timeout_gamma(self) -> float:
        """The discount of V(final_obs) added at a time-limit truncation: gamma, or 0 where
        ``bootstrap_timeouts`` is off."""
        return self.gamma if self.bootstrap_timeouts else 0.0

    @property
    def steps_per_env(self) -> int:
        return max(self.rollout_steps // self.num_envs, 1)

    @property
    def batch_steps(self) -> int:
        return self.steps_per_env * self.num_envs

    @property
    def iterations(self) -> int:
        return max(-(-self.steps // self.batch_steps), 1)

    @property
    def advice_deadline(self) -> float | None:
        """How long a rollout's advice is waited for: ``advice_deadline_s`` for the teachers
        across a network (remote, llm), None (always) for the in-process experts."""
        return None if self.teacher in ("rule", "predictive") else self.advice_deadline_s

    @property
    def teacher_steps(self) -> int:
        return int(self.teacher_fraction * self.steps) if self.algo == "la-ppo" else 0

    def sigma(self, step: int) -> float:
        """KL bound at a step: sigma_start while the teacher guides, then widened linearly."""
        t0, t1 = self.teacher_steps, max(int(self.relax_until * self.steps), self.teacher_steps + 1)
        if step <= t0:
            return self.sigma_start
        frac = min((step - t0) / (t1 - t0), 1.0)
        return self.sigma_start + frac * (self.sigma_end - self.sigma_start)

    def clip(self, step: int) -> float:
        return self.clip_range * max(1.0 - step / self.steps, 0.0)

    def lr(self, step: int) -> float:
        """Adam's step size for the update after ``step`` env steps (``lr_schedule``)."""
        if self.lr_schedule == "constant":
            return self.learning_rate
        return self.learning_rate * max(1.0 - step / self.steps, 0.0)
