"""The served models: load a registry version, validate it, swap it in; decide. No HTTP here.

A request takes the scenario's ``LoadedModel`` once, at its start, and uses only that object:
a reload that swaps in a new one while the request runs leaves it on the old model. Loading and
validation happen off the event loop, under a lock (one reload at a time); the swap is a single
dict assignment.
"""

from __future__ import annotations

import bisect
import itertools
import logging
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.student.engine import Decision, Engine, TorchEngine, softmax
from services.student.fast.engine import NumpyEngine
from services.student.fast.replies import ReplyTemplate
from services.student.replies import ModelReplies, Replies
from services.student.settings import Settings
from telldrive import registry
from telldrive.driving.observation import EGO_STATE_DEFAULT, observation_shape
from telldrive.rl.checkpoint import CheckpointError, load_checkpoint
from telldrive.rl.networks import StudentPolicy

log = logging.getLogger("telldrive.student")

ReloadStatus = Literal["loaded", "unchanged", "refused", "missing"]


class NoModel(LookupError):
    """No model is loaded for the scenario (503)."""


class BadObservation(ValueError):
    """The observation cannot be fed to the model (422); ``cause`` labels the metric."""

    def __init__(self, message: str, cause: str) -> None:
        super().__init__(message)
        self.cause = cause


class ModelRefused(ValueError):
    """A registry version failed validation; the old model keeps serving."""


@dataclass(frozen=True)
class LoadedModel:
    scenario: str
    version: int
    algo: str
    action_names: tuple[str, ...]
    shape: tuple[int, ...]
    engine: Engine
    #: writes the /decide reply: the reference writer or the speed layer's template
    replies: Replies
    path: str
    loaded_at: float  # unix time
    #: trained with the env option ``ego_state``: scenes get the ego-state rows too
    ego_state: bool = EGO_STATE_DEFAULT
    version_label: str = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "version_label", f"v{self.version}")


@dataclass(frozen=True)
class ReloadResult:
    scenario: str
    status: ReloadStatus
    version: int | None  # serving after the call
    previous: int | None  # serving before the call
    message: str


def _describe(obs: Sequence[Any]) -> str:
    lengths = sorted({len(r) if isinstance(r, Sequence) else -1 for r in obs})
    if lengths == [-1]:
        return f"a flat list of {len(obs)} numbers"
    return f"{len(obs)} rows of length {', '.join(str(n) for n in lengths)}"


def build_engine(kind: str, policy: StudentPolicy, shape: tuple[int, ...]) -> Engine:
    if kind == "numpy":
        return NumpyEngine(policy, shape)
    if kind == "torch":
        return TorchEngine(policy, shape)
    raise ValueError(f"unknown engine {kind!r}; expected numpy or torch")


def check_observation(obs: Sequence[Sequence[float]], shape: tuple[int, ...]) -> None:
    """422 unless ``obs`` (nested lists) has the model's [rows, features] shape."""
    rows, cols = shape
    if len(obs) != rows or set(map(len, obs)) != {cols}:
        raise BadObservation(
            f"observation must have shape [{rows}, {cols}] (rows of presence, x, y, vx, vy, "
            f"cos_h, sin_h; row 0 the ego vehicle), got {_describe(obs)}",
            "shape",
        )


def check_finite(arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        where = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise BadObservation(
            f"observation contains NaN or infinity (or a number too large for float32) at "
            f"index {where}",
            "non_finite",
        )


class ModelSet:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.root = Path(settings.registry)
        self.models: dict[str, LoadedModel] = {}
        self.errors: dict[str, str] = {}  # last refusal per scenario
        self._refused: dict[str, int] = {}  # version refused last, not retried by polling
        self._lock = threading.Lock()
        self._rng = np.random.default_rng()
        self.registry_exists: bool | None = None  # None: not looked yet

    @property
    def registry_path(self) -> str:
        """The registry directory in use, absolute (GET /models, /healthz)."""
        return str(self.root.resolve())

    def check_registry(self) -> bool:
        """Whether the registry directory exists; a change is logged (a missing one: WARNING)."""
        exists = self.root.is_dir()
        if exists != self.registry_exists:
            if not exists:
                log.warning(
                    "model registry %s does not exist (settings.registry, "
                    "TELLDRIVE_STUDENT_REGISTRY): nothing to serve until a model is published "
                    "there",
                    self.registry_path,
                )
            elif self.registry_exists is False:
                log.info("model registry %s exists now", self.registry_path)
            self.registry_exists = exists
        return exists

    # --- loading -----------------------------------------------------------------------------

    def load_version(self, scenario: str, version: int) -> LoadedModel:
        """Build and validate a version: shapes, the golden input, finite outputs."""
        path = registry.version_dir(self.root, scenario, version)
        try:
            policy, cfg, spec, _, _ = load_checkpoint(path, scenario)
        except CheckpointError as exc:
            raise ModelRefused(str(exc)) from None
        ego_state = bool(cfg.env_config.get("ego_state", EGO_STATE_DEFAULT))
        # The shape the scenario's observation layout gives (with the ego-state rows if the
        # model was trained with them), unless the operator pinned one.
        shape: tuple[int, ...] = (
            tuple(self.settings.obs_shape)
            if self.settings.obs_shape is not None
            else observation_shape(scenario, ego_state)
        )
        if spec.shape != shape:
            raise ModelRefused(
                f"checkpoint {str(path)!r} expects observations of shape {spec.shape}, "
                f"this service takes {shape} for {scenario!r}"
                + (" (with the ego-state rows)" if ego_state else "")
            )
        if len(spec.action_names) != policy.n_actions or len(set(spec.action_names)) != len(
            spec.action_names
        ):
            raise ModelRefused(f"v{version}: action names {spec.action_names} do not fit")
        engine = build_engine(self.settings.engine, policy, shape)
        golden = registry.golden_observation(shape)
        engine.input[0] = golden
        out = engine.one()
        batch = engine.batch(golden[None])
        if out.logits.shape != (1, policy.n_actions) or out.value.shape != (1,):
            raise ModelRefused(
                f"v{version}: outputs of shape {out.logits.shape}, {out.value.shape}"
            )
        if not (np.isfinite(out.logits).all() and np.isfinite(out.value).all()):
            raise ModelRefused(f"v{version}: non-finite outputs on the golden input")
        if not np.allclose(out.logits, batch.logits, atol=self.settings.golden_atol):
            raise ModelRefused(f"v{version}: single and batched outputs differ")
        try:
            reference = registry.read_golden(path)
        except registry.RegistryError as exc:
            raise ModelRefused(str(exc)) from None
        if reference is not None:
            try:
                ref_logits = np.asarray(reference["logits"], dtype=np.float64)
                ref_value = float(reference["value"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelRefused(f"v{version}: bad golden.json: {exc}") from None
            atol = self.settings.golden_atol
            if ref_logits.shape != (policy.n_actions,) or not (
                np.allclose(out.logits[0], ref_logits, atol=atol, rtol=1e-4)
                and abs(float(out.value[0]) - ref_value) <= atol + 1e-4 * abs(ref_value)
            ):
                raise ModelRefused(
                    f"v{version}: output on the golden input differs from the one recorded "
                    "at publish (corrupt weights?)"
                )
        names = tuple(spec.action_names)
        writer = ReplyTemplate if self.settings.fast_path else ModelReplies
        return LoadedModel(
            scenario=scenario,
            version=version,
            algo=str(cfg.algo),
            action_names=names,
            shape=shape,
            engine=engine,
            replies=writer(scenario, version, names),
            path=str(path),
            loaded_at=time.time(),
            ego_state=ego_state,
        )

    def _swap(self, scenario: str, version: int) -> ReloadResult:
        old = self.models.get(scenario)
        before = old.version if old else None
        try:
            model = self.load_version(scenario, version)
        except ModelRefused as exc:
            self.errors[scenario] = str(exc)
            self._refused[scenario] = version
            log.warning("refused %s v%d: %s", scenario, version, exc)
            keeps = f"; v{before} keeps serving" if before is not None else ""
            return ReloadResult(scenario, "refused", before, before, f"{exc}{keeps}")
        self.models = {**self.models, scenario: model}  # one assignment: requests see old or new
        self.errors.pop(scenario, None)
        self._refused.pop(scenario, None)
        log.info("serving %s v%d (was %s)", scenario, version, before)
        return ReloadResult(scenario, "loaded", version, before, f"serving v{version}")

    def sync(self, scenarios: list[str] | None = None, retry: bool = True) -> list[ReloadResult]:
        """Load the CURRENT version of each scenario that is not served yet.

        ``retry=False`` (polling) skips a version refused before, to avoid reloading it forever.
        """
        results = []
        with self._lock:
            self.check_registry()
            for scenario in scenarios or list(self.settings.scenarios):
                old = self.models.get(scenario)
                before = old.version if old else None
                try:
                    pointer = registry.current(self.root, scenario)
                except registry.RegistryError as exc:
                    self.errors[scenario] = str(exc)
                    results.append(ReloadResult(scenario, "refused", before, before, str(exc)))
                    continue
                if pointer is None:
                    results.append(
                        ReloadResult(scenario, "missing", before, before, "nothing published")
                    )
                elif pointer.version == before:
                    results.append(
                        ReloadResult(scenario, "unchanged", before, before, f"serving v{before}")
                    )
                elif not retry and self._refused.get(scenario) == pointer.version:
                    continue
                else:
                    results.append(self._swap(scenario, pointer.version))
        return results

    def rollback(self, scenario: str) -> ReloadResult:
        """Point the registry back at the previous version and serve it."""
        redis_url = self.settings.redis_url
        try:
            registry.rollback(self.root, scenario, redis_url)
        except registry.AnnounceError as exc:
            log.warning("%s", exc)  # the pointer moved; other replicas catch up by polling
        except registry.RegistryError as exc:
            raise ModelRefused(str(exc)) from None
        (result,) = self.sync([scenario])
        return result

    # --- deciding ----------------------------------------------------------------------------

    def get(self, scenario: str) -> LoadedModel:
        model = self.models.get(scenario)
        if model is None:
            if scenario not in self.settings.scenarios:
                raise NoModel(f"this student does not serve scenario {scenario!r}")
            refused = self.errors.get(scenario)
            why = f" (last reload refused: {refused})" if refused else ""
            raise NoModel(
                f"no model for scenario {scenario!r} yet: publish one with "
                f"`telldrive publish CHECKPOINT --scenario {scenario}`{why}"
            )
        return model

    def decide_one(
        self, model: LoadedModel, obs: Sequence[Sequence[float]], deterministic: bool
    ) -> Decision:
        """``obs``: nested lists of the model's observation shape.

        The softmax and the checks run on Python floats: for five actions that is cheaper than
        any numpy call (engine.py)."""
        check_observation(obs, model.shape)
        engine = model.engine
        buf = engine.input
        # a float64 too large for float32 becomes inf, and the engine's outputs NaN: refused below
        with np.errstate(over="ignore", invalid="ignore"):
            buf[0] = obs  # no new array: numpy converts the lists straight into the buffer
            values = engine.values()
        n = len(values) - 1
        # float32 numbers: their float64 sum is finite exactly when every one of them is
        if not math.isfinite(sum(values)):
            check_finite(buf)  # the observation's fault: say where
            raise BadObservation(
                "the model gives non-finite outputs for this observation", "non_finite"
            )
        logits = values[:n]
        top = max(logits)
        exps = [math.exp(v - top) for v in logits]
        total = sum(exps)
        probs = [e / total for e in exps]
        return Decision(self._choose(probs, deterministic), probs, values[n])

    def decide_batch(
        self,
        model: LoadedModel,
        observations: Sequence[Sequence[Sequence[float]]],
        deterministic: bool,
    ) -> list[Decision]:
        for k, obs in enumerate(observations):
            try:
                check_observation(obs, model.shape)
            except BadObservation as exc:
                raise BadObservation(f"observations[{k}]: {exc}", exc.cause) from None
        with np.errstate(over="ignore"):
            arr = np.asarray(observations, dtype=np.float32)
        check_finite(arr)
        out = model.engine.batch(arr)
        probs = softmax(out.logits)
        if not (np.isfinite(out.value).all() and np.isfinite(probs).all()):
            raise BadObservation(
                "the model gives non-finite outputs for an observation", "non_finite"
            )
        return [
            Decision(self._choose(p, deterministic), p, v)
            for p, v in zip(probs.tolist(), out.value.tolist(), strict=True)
        ]

    def _choose(self, probs: list[float], deterministic: bool) -> int:
        if deterministic:
            return probs.index(max(probs))  # the first of equal maxima, as argmax
        cumulative = list(itertools.accumulate(probs))
        return min(bisect.bisect_left(cumulative, self._rng.random()), len(probs) - 1)
