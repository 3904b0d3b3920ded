"""The experiment config: methods x scenarios x seeds at a step budget, validated up front.

Everything that can be wrong with a config (an unknown method, scenario or key, a budget no
method can train on, an env override highway-env does not know) is reported by
:func:`load_config` as one :class:`ExperimentConfigError` naming the field, before any cell runs.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from telldrive.schemas import SCENARIOS, ScenarioName

MethodName = Literal["la-ppo", "a-ppo", "v-ppo", "dqn", "a2c", "recurrent-ppo", "teacher-only"]
METHODS: tuple[MethodName, ...] = get_args(MethodName)
#: Trained by telldrive.rl.Trainer.
OURS: tuple[MethodName, ...] = ("la-ppo", "a-ppo", "v-ppo")
#: the most envs a cell may have
MAX_ENVS = 16
#: Trained by Stable-Baselines3 / sb3-contrib.
SB3: tuple[MethodName, ...] = ("dqn", "a2c", "recurrent-ppo")
#: The paper's rollout buffer N_B (all envs together).
ROLLOUT = 1600
#: Held-out traffic, per scenario: denser, with twice the paper's share of abnormal-speed
#: drivers (30% instead of 15%), on top of the experiment's env config; never trained on. The
#: intersection's differs from the teacher loop's denser config (bench/teacher_loop.py's
#: intersection-dense: 14 initial vehicles, spawn 0.8, the default driver mix).
HELDOUT_TRAFFIC: dict[str, dict[str, Any]] = {
    "intersection": {
        "initial_vehicle_count": 12,
        "spawn_probability": 0.7,
        "traffic": {"abnormal_share": 0.3},
    },
    "merge": {"vehicles_count": 12, "traffic": {"abnormal_share": 0.3}},
    "highway": {"vehicles_count": 30, "vehicles_density": 1.3, "traffic": {"abnormal_share": 0.3}},
}


class ExperimentConfigError(ValueError):
    """A config that cannot run; ``field`` is its dotted path (``overrides.dqn.batch_size``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EvalConfig(_Strict):
    """One evaluation for every method: same episodes (seed + k), metrics, greedy policy."""

    episodes: int = Field(default=100, ge=1, description="final evaluation, for the table")
    every: int = Field(default=500, ge=1, description="env steps between curve points")
    curve_episodes: int = Field(default=5, ge=1, description="episodes per curve point")
    seed: int = Field(default=10_000, ge=0, description="episode k uses seed + k")
    curve_seed: int | None = Field(
        default=None,
        ge=0,
        description="curve episode k uses curve_seed + k; default seed + episodes, after the "
        "test's: la-ppo reflects on its curve episodes, so they must not be test episodes",
    )

    heldout_episodes: int | None = Field(
        default=None,
        ge=0,
        description="final evaluation on the scenario's held-out traffic (HELDOUT_TRAFFIC), "
        "episodes seed + k like the test; default: as many as the test, 0: none",
    )

    @property
    def heldout(self) -> int:
        return self.episodes if self.heldout_episodes is None else self.heldout_episodes

    @property
    def curve_start(self) -> int:
        return self.seed + self.episodes if self.curve_seed is None else self.curve_seed

    def resolved(self) -> dict[str, Any]:
        """As recorded in a cell's spec: the curve's seed and the held-out episodes resolved."""
        return {
            **self.model_dump(),
            "curve_seed": self.curve_start,
            "heldout_episodes": self.heldout,
        }


class TeacherConfig(_Strict):
    """The teacher: guides la-ppo and acts alone as ``teacher-only`` (DiLu-style)."""

    backend: Literal["rule", "predictive", "openai"] = Field(
        default="rule",
        description="rule: the offline expert; predictive: the offline expert that simulates "
        "each Scene forward (telldrive.teachers.predictive; about 0.3 s a decision on the "
        "intersection, the rule teacher elsewhere); openai: an OpenAI-compatible LLM",
    )
    base_url: str | None = Field(default=None, description="e.g. http://127.0.0.1:11434/v1")
    model: str | None = Field(default=None, description="e.g. gpt-4o-mini")
    api_key_env: str | None = Field(
        default=None, description="name of the environment variable holding the API key"
    )
    temperature: float = Field(default=0.0, ge=0.0, le=2.0)
    timeout_s: float = Field(default=20.0, gt=0.0, description="per LLM attempt")
    max_retries: int = Field(default=2, ge=0)
    memory_url: str | None = Field(default=None, description="memory service for few-shots")
    prompt_version: str | None = Field(
        default=None,
        description="template folder in telldrive/teachers/prompts (v1, small); default: the "
        "engine's (TELLDRIVE_TEACHER_PROMPT_VERSION, else v1)",
    )
    max_tokens: int | None = Field(
        default=None, ge=16, description="per LLM reply; default: the engine's (600)"
    )
    check: bool = Field(default=True, description="reach base_url/models before any run")

    @field_validator("base_url", "memory_url")
    @classmethod
    def _url(cls, v: str | None) -> str | None:
        if v is not None and not re.match(r"^https?://[^\s/]+", v):
            raise ValueError(f"expected an http:// or https:// URL, got {v!r}")
        return v

    @property
    def label(self) -> str:
        return self.backend if self.backend != "openai" else str(self.model)

    @property
    def offline(self) -> bool:
        """An in-process expert (rule, predictive): deterministic, deciding from the state."""
        return self.backend != "openai"


# -- per-method hyperparameters (overrides.<method>) ---------------------------------------


class TeacherOnlyParams(_Strict):
    """The experiment's ``teacher`` acts every step. With the rule backend it can first run the
    closed loop (``telldrive.teachers.loop``: drive, reflect, validate, keep or roll back) for
    ``loop_rounds`` rounds on its own reflection and validation seeds, then be tested as the
    loop left it (its parameters, lessons and memory)."""

    loop_rounds: int = Field(
        default=0, ge=0, le=50, description="closed-loop rounds before the test; 0: no loop"
    )
    loop_episodes: int = Field(default=100, ge=1, description="episodes driven per round")
    loop_validation_episodes: int = Field(
        default=100, ge=1, description="validation episodes that keep or roll back a lesson"
    )


class DQNParams(_Strict):
    learning_rate: float = Field(default=5e-4, gt=0)
    buffer_size: int = Field(default=15_000, ge=1)
    learning_starts: int = Field(default=200, ge=0)
    batch_size: int = Field(default=128, ge=1)
    tau: float = Field(default=1.0, gt=0, le=1)
    gamma: float = Field(default=0.99, gt=0, le=1)
    train_freq: int = Field(default=1, ge=1)
    gradient_steps: int = Field(default=1, ge=-1)
    target_update_interval: int = Field(default=50, ge=1)
    exploration_fraction: float = Field(default=0.1, gt=0, le=1)
    exploration_initial_eps: float = Field(default=1.0, ge=0, le=1)
    exploration_final_eps: float = Field(default=0.05, ge=0, le=1)
    max_grad_norm: float = Field(default=10.0, gt=0)
    net_arch: list[int] = Field(default=[128, 128], min_length=1)


class A2CParams(_Strict):
    learning_rate: float = Field(default=5e-4, gt=0)
    n_steps: int = Field(default=5, ge=1, description="per env")
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=1.0, ge=0, le=1)
    ent_coef: float = Field(default=0.0, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float = Field(default=0.5, gt=0)
    use_rms_prop: bool = True
    normalize_advantage: bool = False
    net_arch: list[int] = Field(default=[128, 128], min_length=1)


class RecurrentPPOParams(_Strict):
    learning_rate: float = Field(default=5e-4, gt=0)
    n_steps: int | None = Field(default=None, ge=1, description="per env; default 1600/num_envs")
    batch_size: int = Field(default=128, ge=2)
    n_epochs: int = Field(default=10, ge=1)
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    clip_range: float = Field(default=0.2, gt=0, description="initial; decays linearly to 0")
    ent_coef: float = Field(default=0.01, ge=0)
    vf_coef: float = Field(default=0.5, ge=0)
    max_grad_norm: float = Field(default=0.5, gt=0)
    lstm_hidden_size: int = Field(default=128, ge=1)
    net_arch: list[int] = Field(default=[128, 128], min_length=1)


SB3_PARAMS: dict[str, type[_Strict]] = {
    "dqn": DQNParams,
    "a2c": A2CParams,
    "recurrent-ppo": RecurrentPPOParams,
}
#: TrainConfig fields the experiment sets itself (overriding them per method is an error).
OURS_RESERVED = frozenset(
    {"scenario", "algo", "seed", "steps", "num_envs", "env_config"}
    | {"eval_every", "eval_episodes", "eval_seed"}
)


def env_counts(v: Any) -> int | dict[str, int]:
    """``num_envs`` checked: a count from 1 to ``MAX_ENVS``, or a mapping of methods (and
    ``default``) to counts; ExperimentConfigError names the entry (``num_envs.la-ppo``)."""

    def count(x: Any, field: str) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= MAX_ENVS:
            raise ExperimentConfigError(
                field, f"expected a whole number from 1 to {MAX_ENVS}, got {x!r}"
            )
        return x

    if not isinstance(v, Mapping):
        return count(v, "num_envs")
    out: dict[str, int] = {}
    for key, x in v.items():
        if key != "default" and key not in METHODS:
            raise ExperimentConfigError(
                f"num_envs.{key}", f"not a method; expected default or one of {', '.join(METHODS)}"
            )
        out[key] = count(x, f"num_envs.{key}")
    return out


class ExperimentConfig(_Strict):
    """methods x scenarios x seeds, each trained for ``steps`` env steps and evaluated alike."""

    name: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=80, description="results/<name>/"
    )
    methods: list[MethodName] = Field(min_length=1)
    scenarios: list[ScenarioName] = Field(min_length=1)
    seeds: list[int] = Field(min_length=1)
    steps: int = Field(ge=1, description="env steps per trained cell")
    num_envs: int | dict[str, int] = Field(
        default=1,
        description="envs per cell: one count for every method, or a mapping of methods (and "
        "`default`, 1 unless given) to counts, 1 to 16",
    )
    eval: EvalConfig = Field(default_factory=EvalConfig)
    env_config: dict[str, Any] = Field(default_factory=dict, description="all scenarios")
    scenario_env_config: dict[ScenarioName, dict[str, Any]] = Field(
        default_factory=dict, description="per scenario, on top of env_config"
    )
    teacher: TeacherConfig = Field(default_factory=TeacherConfig)
    overrides: dict[MethodName, dict[str, Any]] = Field(default_factory=dict)

    @field_validator("methods", "scenarios", "seeds")
    @classmethod
    def _unique(cls, v: list[Any]) -> list[Any]:
        seen = [x for i, x in enumerate(v) if x in v[:i]]
        if seen:
            raise ValueError(f"{seen[0]!r} is listed twice")
        return v

    @field_validator("num_envs", mode="before")
    @classmethod
    def _env_counts(cls, v: Any) -> Any:
        return env_counts(v)  # its ExperimentConfigError names the entry (_first_error)

    def envs_for(self, method: MethodName) -> int:
        """The env count of the method's cells (``num_envs``, or its entry in the mapping)."""
        if isinstance(self.num_envs, int):
            return self.num_envs
        return self.num_envs.get(method, self.num_envs.get("default", 1))

    def env_for(self, scenario: ScenarioName) -> dict[str, Any]:
        from telldrive.driving import deep_merge

        return deep_merge(self.env_config, self.scenario_env_config.get(scenario, {}))


# -- cells ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One run: a method on a scenario with a seed; ``spec`` is all it needs (JSON)."""

    method: MethodName
    scenario: ScenarioName
    seed: int
    spec: dict[str, Any]

    @property
    def key(self) -> str:
        return f"{self.scenario}/{self.method}/seed{self.seed}"

    @property
    def trained(self) -> bool:
        return self.method != "teacher-only"

    @property
    def steps(self) -> int:
        return int(self.spec["steps"]) if self.trained else 0

    @property
    def inputs(self) -> dict[str, Any]:
        """What the config asked of this cell: a finished cell is reused only for the same."""
        return dict(json.loads(json.dumps(self.spec["inputs"])))


def cells(cfg: ExperimentConfig) -> list[Cell]:
    """The grid in config order. The offline teachers are deterministic: one teacher-only cell."""
    out: list[Cell] = []
    for scenario in cfg.scenarios:
        for method in cfg.methods:
            seeds = cfg.seeds
            if method == "teacher-only" and cfg.teacher.offline:
                seeds = cfg.seeds[:1]
            for seed in seeds:
                out.append(Cell(method, scenario, seed, cell_spec(cfg, method, scenario, seed)))
    return out


def method_params(cfg: ExperimentConfig, method: MethodName) -> dict[str, Any]:
    """The method's full hyperparameters: defaults, then ``overrides.<method>``."""
    given = cfg.overrides.get(method, {})
    if method in OURS:
        return dict(given)
    model = TeacherOnlyParams if method == "teacher-only" else SB3_PARAMS[method]
    params = model.model_validate(given).model_dump()
    if method == "recurrent-ppo" and params["n_steps"] is None:
        params["n_steps"] = max(ROLLOUT // cfg.envs_for(method), 1)
    return params


def train_config(
    cfg: ExperimentConfig, method: MethodName, scenario: ScenarioName, seed: int
) -> Any:
    """The TrainConfig of one of our cells (la-ppo, a-ppo, v-ppo)."""
    from telldrive.rl import TrainConfig

    given = dict(cfg.overrides.get(method, {}))
    if method == "la-ppo" and cfg.teacher.backend == "predictive":
        given.setdefault("teacher", "predictive")
    return TrainConfig(
        scenario=scenario,
        algo=method,  # type: ignore[arg-type]
        seed=seed,
        steps=cfg.steps,
        num_envs=cfg.envs_for(method),
        env_config=cfg.env_for(scenario),
        eval_every=cfg.eval.every,
        eval_episodes=cfg.eval.curve_episodes,
        eval_seed=cfg.eval.curve_start,
        **given,
    )


def heldout_config(cfg: ExperimentConfig, scenario: ScenarioName) -> dict[str, Any]:
    """The env config of the held-out evaluation: the cell's, then ``HELDOUT_TRAFFIC``."""
    from telldrive.driving import deep_merge

    return deep_merge(cfg.env_for(scenario), HELDOUT_TRAFFIC[scenario])


def cell_spec(
    cfg: ExperimentConfig, method: MethodName, scenario: ScenarioName, seed: int
) -> dict[str, Any]:
    spec: dict[str, Any] = {
        "method": method,
        "scenario": scenario,
        "seed": seed,
        "steps": cfg.steps,
        "num_envs": cfg.envs_for(method),
        "eval": cfg.eval.resolved(),
        "env_config": cfg.env_for(scenario),
        "heldout_config": heldout_config(cfg, scenario),
    }
    # The config's own words, not the resolved defaults: a default added to TrainConfig later
    # does not make the finished cells of an earlier run look foreign (each records versions).
    spec["inputs"] = {
        **spec,
        "overrides": cfg.overrides.get(method, {}),
        "teacher": cfg.teacher.model_dump() if method in ("la-ppo", "teacher-only") else None,
    }
    if method in OURS:
        spec["train_config"] = train_config(cfg, method, scenario, seed).model_dump(mode="json")
    else:
        spec["params"] = method_params(cfg, method)
    if method in ("la-ppo", "teacher-only"):
        spec["teacher"] = cfg.teacher.model_dump()
    return spec


# -- validation ------------------------------------------------------------------------------


def _loc(parts: tuple[int | str, ...]) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _first_error(exc: ValidationError, prefix: str = "") -> ExperimentConfigError:
    err = exc.errors()[0]
    raised = err.get("ctx", {}).get("error")
    if isinstance(raised, ExperimentConfigError) and not prefix:
        return raised  # a validator's own, naming its field (num_envs.la-ppo)
    loc = tuple(p for p in err["loc"] if p not in ("function-after", "function-plain", "[key]"))
    field = _loc(loc)
    if prefix:
        field = f"{prefix}.{field}" if field else prefix
    msg = str(err["msg"]).removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    elif err["type"] == "literal_error" and loc and loc[0] == "methods":
        msg = f"unknown method {err['input']!r}; expected one of {', '.join(METHODS)}"
    elif err["type"] == "literal_error" and loc and loc[0] == "scenarios":
        msg = f"unknown scenario {err['input']!r}; expected one of {', '.join(SCENARIOS)}"
    elif err["type"] == "literal_error" and loc and loc[0] == "overrides":
        msg = f"unknown method {err['input']!r}; expected one of {', '.join(METHODS)}"
    elif err["type"] == "missing":
        msg = "required"
    return ExperimentConfigError(field, msg)


def parse_config(data: Any, default_name: str | None = None) -> ExperimentConfig:
    """Validate a config mapping (the parsed YAML); raises ExperimentConfigError naming a field."""
    if not isinstance(data, Mapping):
        raise ExperimentConfigError("", "the config must be a mapping of keys to values")
    data = dict(data)
    if default_name is not None:
        data.setdefault("name", default_name)
    try:
        cfg = ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise _first_error(exc) from None
    _check(cfg)
    return cfg


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate a YAML (or JSON) experiment config; ``name`` defaults to the file stem."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ExperimentConfigError("", f"cannot read {p}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ExperimentConfigError("", f"{p} is not valid YAML: {exc}".splitlines()[0]) from None
    return parse_config(data, default_name=re.sub(r"[^A-Za-z0-9._-]", "-", p.stem))


def _check(cfg: ExperimentConfig) -> None:
    """Cross-field checks: env overrides, per-method hyperparameters, budgets, the teacher."""
    from telldrive.driving import ConfigError, check_config

    def env_error(field: str, exc: ConfigError, scenario: str) -> ExperimentConfigError:
        key = re.search(r"key '([^']+)'", str(exc))
        return ExperimentConfigError(
            f"{field}.{key.group(1)}" if key else field, f"{exc} (scenario {scenario})"
        )

    for name, over in cfg.scenario_env_config.items():
        if name not in cfg.scenarios:
            raise ExperimentConfigError(
                f"scenario_env_config.{name}", f"{name} is not in scenarios"
            )
        try:
            check_config(name, over)
        except ConfigError as exc:
            raise env_error(f"scenario_env_config.{name}", exc, name) from None
    for scenario in cfg.scenarios:
        try:
            check_config(scenario, cfg.env_config)
        except ConfigError as exc:
            raise env_error("env_config", exc, scenario) from None
        if cfg.eval.heldout:
            try:
                check_config(scenario, heldout_config(cfg, scenario))
            except ConfigError as exc:
                raise ExperimentConfigError(
                    "eval.heldout_episodes",
                    f"the held-out traffic on top of env_config does not validate: {exc} "
                    f"(scenario {scenario}); set eval.heldout_episodes: 0 to leave it out",
                ) from None
    tc = cfg.teacher
    if tc.backend == "openai":
        if not tc.base_url:
            raise ExperimentConfigError("teacher.base_url", "required with backend openai")
        if not tc.model:
            raise ExperimentConfigError("teacher.model", "required with backend openai")
    if tc.prompt_version is not None:
        from telldrive.names import prompt_versions

        known = prompt_versions()
        if tc.prompt_version not in known:
            raise ExperimentConfigError(
                "teacher.prompt_version",
                f"unknown prompt version {tc.prompt_version!r}; known: {', '.join(known)}",
            )
    for method in cfg.methods:
        _check_method(cfg, method)


def test_seeds(cfg: ExperimentConfig) -> range:
    """The seeds of the final tests: ``eval.seed + k`` for the default traffic's episodes and
    for the held-out traffic's (the same seeds, as many as the longer of the two)."""
    return range(cfg.eval.seed, cfg.eval.seed + max(cfg.eval.episodes, cfg.eval.heldout))


def _check_test_seeds(cfg: ExperimentConfig, method: MethodName, tcfg: Any) -> None:
    """The final test's episodes are none that training saw: the curve's (la-ppo reflects on
    them), reflection's validation, hindsight rounds, checkpoint selection."""
    test = test_seeds(cfg)
    hit = tcfg.seeds_overlapping(test)
    if hit is not None:
        name, seen = hit
        hint = ""
        if name == "eval_seed":
            where, what = "eval.curve_seed", "curve"
        elif name in cfg.overrides.get(method, {}):  # the user's override moved it there
            where, what = f"overrides.{method}.{name}", name
        else:  # a default: the test seeds moved onto it
            where, what = "eval.seed", f"{name} (default)"
            hint = f" (or set overrides.{method}.{name})"
        raise ExperimentConfigError(
            where,
            f"{method}'s {what} episodes (seeds {seen.start}-{seen.stop - 1}) overlap the "
            f"final test's (eval.seed + k: {test.start}-{test.stop - 1}); test episodes "
            f"must be ones training never saw{hint}",
        )


def loop_seeds(params: dict[str, Any]) -> dict[str, range]:
    """The seeds teacher-only's closed loop drives: its reflection rounds and its validation."""
    from telldrive.teachers.loop import LoopConfig

    reflect, validation = LoopConfig.reflect_seed, LoopConfig.validation_seed  # its defaults
    rounds, per = params["loop_rounds"], params["loop_episodes"]
    return {
        "loop_episodes": range(reflect, reflect + rounds * per),
        "loop_validation_episodes": range(
            validation, validation + params["loop_validation_episodes"]
        ),
    }


def _check_loop(cfg: ExperimentConfig, params: dict[str, Any]) -> None:
    field = "overrides.teacher-only.loop_rounds"
    if cfg.teacher.backend != "rule":
        raise ExperimentConfigError(
            field, f"the closed loop drives the rule teacher, not backend {cfg.teacher.backend}"
        )
    test = test_seeds(cfg)
    for name, seen in loop_seeds(params).items():
        if seen.start < test.stop and test.start < seen.stop:
            raise ExperimentConfigError(
                "eval.seed",
                f"teacher-only's loop drives seeds {seen.start}-{seen.stop - 1} "
                f"(overrides.teacher-only.{name}), which overlap the final test's "
                f"({test.start}-{test.stop - 1}); test episodes must be ones the loop never saw",
            )


def _check_method(cfg: ExperimentConfig, method: MethodName) -> None:
    field = f"overrides.{method}"
    given = cfg.overrides.get(method, {})
    if not isinstance(given, dict):
        raise ExperimentConfigError(field, "expected a mapping of hyperparameters")
    if method in OURS:
        from telldrive.rl import TrainConfig

        for key in given:
            if key == "num_envs":
                raise ExperimentConfigError(
                    f"{field}.{key}",
                    f"set by the experiment's num_envs; per method: num_envs: {{{method}: N}}",
                )
            if key in OURS_RESERVED:
                raise ExperimentConfigError(
                    f"{field}.{key}", "set by the experiment (steps, seeds, eval, env_config...)"
                )
            if key not in TrainConfig.model_fields:
                raise ExperimentConfigError(f"{field}.{key}", "unknown key")
        if method == "la-ppo" and cfg.teacher.backend != "rule" and "teacher" in given:
            raise ExperimentConfigError(
                f"{field}.teacher",
                f"the experiment's teacher (backend {cfg.teacher.backend}) guides la-ppo",
            )
        try:
            tcfg = train_config(cfg, method, cfg.scenarios[0], cfg.seeds[0])
        except ValidationError as exc:
            raise _first_error(exc, field) from None
        _check_test_seeds(cfg, method, tcfg)
        return
    try:
        params = method_params(cfg, method)
    except ValidationError as exc:
        raise _first_error(exc, field) from None
    budget = f"the budget (steps: {cfg.steps})"
    n_envs = cfg.envs_for(method)
    if method in ("a2c", "recurrent-ppo"):
        rollout = params["n_steps"] * n_envs
        if rollout > cfg.steps:
            raise ExperimentConfigError(
                f"{field}.n_steps",
                f"one rollout (n_steps x num_envs = {rollout}) is more than {budget}: "
                "no update would ever happen; lower n_steps or raise steps",
            )
    if method == "recurrent-ppo" and params["batch_size"] > params["n_steps"] * n_envs:
        raise ExperimentConfigError(
            f"{field}.batch_size",
            f"{params['batch_size']} is more than one rollout ({params['n_steps']} x "
            f"{n_envs} envs)",
        )
    if method == "teacher-only" and params["loop_rounds"]:
        _check_loop(cfg, params)
    if method == "dqn" and params["learning_starts"] >= cfg.steps:
        raise ExperimentConfigError(
            f"{field}.learning_starts",
            f"{params['learning_starts']} is not below {budget}: DQN would never learn",
        )
