"""Evaluate a driving policy over episodes: success, return, speed, delta TTCP, decision time."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from telldrive.driving import action_index, action_names, make_env, scene_from_env
from telldrive.schemas import ActionName, Scene
from telldrive.teachers import RandomPolicy, RuleTeacher

POLICIES = ("rule", "random", "idm", "llm", "predictive")
#: Policies whose decision depends on the state alone: evaluated batched (the same episodes).
#: Not ``random`` (its draws follow the order of the calls) nor ``llm`` (its cache and its
#: endpoint's latency).
STATE_ONLY = ("rule", "idm")

#: Torch threads while decisions are timed. The student is a tiny network: more threads only
#: contend (on a busy machine, 100x slower), and the student service runs it on one thread too.
DECISION_THREADS = 1
#: How ``decision_ms`` is measured, wherever it is reported (eval, training logs, experiments).
DECISION_TIMING = (
    "time per decision: wall clock (time.perf_counter) of the policy's own call for one state "
    f"(for a student, one forward pass; for a teacher, its reasoning or LLM request), "
    f"{DECISION_THREADS} torch thread, mean over all steps of all episodes; the environment's "
    "step and the Scene's construction are not counted"
)


@contextmanager
def decision_threads() -> Iterator[None]:
    """Run the block with torch limited to ``DECISION_THREADS`` threads, as the student service
    does (restored after). Every timed decision goes through here, so that all tables agree."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(DECISION_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    crashed: bool
    timed_out: bool
    episode_return: float
    mean_speed: float
    mean_delta_ttcp: float | None
    decision_ms: float
    steps: int


@dataclass
class EpisodeTrace:
    """One episode step by step: s_t, a_t, r_t and whether step t ended in an infraction."""

    scenario: str
    seed: int
    scenes: list[Scene] = field(default_factory=list)
    actions: list[ActionName] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    infractions: list[bool] = field(default_factory=list)
    #: the observation o_t the policy saw at each step (for corrections into D_T)
    observations: list[Any] = field(default_factory=list)
    crashed: bool = False
    success: bool = False

    def stepped(
        self, obs: Any, scene: Scene, action: ActionName, reward: float, crashed: bool
    ) -> None:
        """Step t: what the policy saw, what it did, and what came of it."""
        self.observations.append(obs)
        self.scenes.append(scene)
        self.actions.append(action)
        self.rewards.append(float(reward))
        self.infractions.append(bool(crashed))

    def ended(self, info: dict[str, Any]) -> None:
        self.crashed, self.success = bool(info["crashed"]), bool(info["success"])


@dataclass(frozen=True)
class EvalSummary:
    scenario: str
    policy: str
    episodes: int
    seed: int
    success_rate: float
    crash_rate: float
    timeout_rate: float
    mean_return: float
    mean_speed: float
    mean_delta_ttcp: float | None
    decision_ms: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def critical_delta_ttcp(scene: Scene) -> float | None:
    """|delta TTCP| of the most critical conflict (smallest TTCP), None without conflict."""
    best: tuple[float, float] | None = None
    for v in scene.vehicles:
        c = v.conflict
        if c is None or c.ttcp is None or c.delta_ttcp is None:
            continue
        if best is None or c.ttcp < best[0]:
            best = (c.ttcp, abs(c.delta_ttcp))
    return None if best is None else best[1]


#: (env, scene, observation) -> action index.
Chooser = Callable[[Any, Scene, Any], int]


def make_chooser(policy: str, seed: int, llm: Any = None) -> tuple[Chooser, dict[str, Any]]:
    """A Chooser for ``policy``, and the env config the policy needs. ``llm``: the in-process
    LLM teacher (``telldrive.teachers.llm.LLMTeacher``) for policy ``llm``."""
    if policy == "llm":
        if llm is None:
            raise ValueError("policy 'llm' needs an LLMTeacher (telldrive.teachers.llm)")
        return (lambda env, scene, obs: action_index(env, llm.advise_one(scene).action)), {}
    if policy == "rule":
        teacher = RuleTeacher()
        return (lambda env, scene, obs: action_index(env, teacher.advise_one(scene).action)), {}
    if policy == "predictive":
        # The model-predictive teacher (telldrive.teachers.predictive), built from the env's
        # own config (the Scene does not carry the traffic's mean speed or the episode's
        # duration).
        from telldrive.teachers.predictive import PredictiveByConfig

        return PredictiveByConfig().chooser(), {}
    if policy == "random":
        rnd = RandomPolicy(seed)
        return (lambda env, scene, obs: action_index(env, rnd.choose(scene))), {}
    if policy == "idm":
        # highway-env's IDM/MOBIL drives the ego vehicle; the action is ignored.
        return (lambda env, scene, obs: action_index(env, "cruise")), {"ego_policy": "idm"}
    raise ValueError(f"unknown policy {policy!r}; expected one of {', '.join(POLICIES)}")


def policy_chooser(policy: Any, deterministic: bool = True, generator: Any = None) -> Chooser:
    """A chooser for a student network (``StudentPolicy``): the greedy action, or one sampled
    from its distribution (from ``generator``, a ``torch.Generator``, when given: reproducible
    for the same order of calls)."""
    import torch

    def choose(env: Any, scene: Any, obs: Any) -> int:
        with torch.no_grad():
            logits = policy(torch.as_tensor(obs, dtype=torch.float32)[None]).logits[0]
        if deterministic:
            return int(torch.argmax(logits))
        probs = torch.softmax(logits, dim=-1)
        return int(torch.multinomial(probs, 1, generator=generator))

    return choose


#: Episodes simulated as one batch at most (a longer evaluation runs batch after batch).
MAX_BATCH = 64


def run_episodes(
    scenario: str,
    chooser: Chooser,
    episodes: int,
    seed: int,
    env_config: dict[str, Any] | None = None,
    on_episode: Callable[[EpisodeTrace], None] | None = None,
    record: Recording | None = None,
    batch: int | None = None,
) -> Iterator[EpisodeResult]:
    """Episode k uses seed ``seed + k``: the same seed gives the same episodes for every policy.

    With ``on_episode``, each episode's trace (its Scenes, actions, rewards, infractions) is
    handed to it when the episode ends, before its result is yielded. With ``record``, each
    episode is also written as a video (``telldrive.video``); rendering does not change the
    simulation, so the episodes are the same.

    With ``batch`` (``MAX_BATCH``, say), for a chooser that depends on the state alone: up to
    ``batch`` episodes at a time are simulated as one batch (``run_episodes_batched``), the
    same episodes and traces faster. They run one by one where the batched simulator does not
    apply: with ``record``, or a config that names another simulation or that the batched
    simulator does not reproduce.
    """
    simulation = (env_config or {}).get("simulation", "batched")
    if batch is not None and record is None and simulation == "batched":
        from telldrive.driving.batched import BatchedUnsupported

        handed: list[EpisodeTrace] = []

        def hand_on(trace: EpisodeTrace) -> None:
            handed.append(trace)
            assert on_episode is not None
            on_episode(trace)

        sink = hand_on if on_episode is not None else None
        seeds = range(seed, seed + episodes)
        try:
            batched = run_episodes_batched(scenario, chooser, seeds, env_config, sink, batch)
        except BatchedUnsupported:
            if handed:  # not at the first reset: never hand an episode on twice
                raise
        else:
            yield from batched
            return
    env = make_env(scenario, env_config, render_mode="rgb_array" if record else None)
    names = action_names(env)
    with decision_threads():
        yield from _episodes(env, names, scenario, chooser, episodes, seed, on_episode, record)


class _Tally:
    """What one episode adds up step by step, into its ``EpisodeResult``."""

    def __init__(self) -> None:
        self.ret, self.decide_s, self.steps = 0.0, 0.0, 0
        self.speeds: list[float] = []
        self.deltas: list[float] = []

    def decided(self, scene: Scene, seconds: float) -> None:
        self.decide_s += seconds
        d = critical_delta_ttcp(scene)
        if d is not None and math.isfinite(d):
            self.deltas.append(d)

    def stepped(self, reward: float, info: dict[str, Any]) -> None:
        self.ret += float(reward)
        self.speeds.append(float(info["speed"]))
        self.steps += 1

    def result(self, info: dict[str, Any]) -> EpisodeResult:
        return EpisodeResult(
            success=bool(info["success"]),
            crashed=bool(info["crashed"]),
            timed_out=bool(not info["success"] and not info["crashed"]),
            episode_return=self.ret,
            mean_speed=float(np.mean(self.speeds)),
            mean_delta_ttcp=float(np.mean(self.deltas)) if self.deltas else None,
            decision_ms=1000.0 * self.decide_s / max(self.steps, 1),
            steps=self.steps,
        )


def _episodes(
    env: Any,
    names: list[ActionName],
    scenario: str,
    chooser: Chooser,
    episodes: int,
    seed: int,
    on_episode: Callable[[EpisodeTrace], None] | None,
    record: Recording | None = None,
) -> Iterator[EpisodeResult]:
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            trace = EpisodeTrace(scenario, seed + k) if on_episode is not None else None
            video = record.start(env, scenario, seed + k) if record is not None else None
            tally, done = _Tally(), False
            info: dict[str, Any] = {}
            while not done:
                scene = scene_from_env(env)
                t0 = time.perf_counter()
                action = chooser(env, scene, obs)
                tally.decided(scene, time.perf_counter() - t0)
                if video is not None and record is not None:
                    video.decided(names[int(action)], record.advice(scene), scene.tau_min)
                seen = obs
                obs, reward, terminated, truncated, info = env.step(action)
                if video is not None:
                    video.stepped()
                tally.stepped(float(reward), info)
                done = terminated or truncated
                if trace is not None:
                    trace.stepped(seen, scene, names[int(action)], reward, info["crashed"])
            if trace is not None and on_episode is not None:
                trace.ended(info)
                on_episode(trace)
            if video is not None and record is not None:
                record.written.append(video.close(outcome_label(info)))
            yield tally.result(info)
    finally:
        env.close()


def run_episodes_batched(
    scenario: str,
    chooser: Chooser,
    seeds: Sequence[int],
    env_config: dict[str, Any] | None = None,
    on_episode: Callable[[EpisodeTrace], None] | None = None,
    batch: int = MAX_BATCH,
) -> list[EpisodeResult]:
    """One episode per seed, ``batch`` at a time: one env per episode, their vehicles simulated
    as one batch at each step (``simulation: "batched"``, which follows the trajectory of each
    env run alone). The chooser decides for each env on its own, so for a chooser that depends
    on the state alone (a greedy student, the rule teacher; not ``random``, whose draws follow
    the order of the calls) the results and the traces are those of ``run_episodes`` on the
    same seeds (tests/test_evaluation.py), faster (measured in docs/simulation.md).
    ``on_episode`` gets each batch's traces in episode order once the batch has ended.

    Raises ``BatchedUnsupported`` (at the first reset) for a config the batched simulator does
    not reproduce; ``run_episodes(batch=...)`` runs one by one then."""
    if batch < 1:
        raise ValueError(f"batch must be at least 1, got {batch}")
    config = {**(env_config or {}), "simulation": "batched"}
    results: list[EpisodeResult] = []
    for start in range(0, len(seeds), batch):
        results += _batch_of_episodes(
            scenario, chooser, seeds[start : start + batch], config, on_episode
        )
    return results


def _batch_of_episodes(
    scenario: str,
    chooser: Chooser,
    seeds: Sequence[int],
    config: dict[str, Any],
    on_episode: Callable[[EpisodeTrace], None] | None,
) -> list[EpisodeResult]:
    envs: list[Any] = []
    try:
        for _ in seeds:
            envs.append(make_env(scenario, config))
        names = action_names(envs[0])
        obs = [env.reset(seed=seed)[0] for seed, env in zip(seeds, envs, strict=True)]
        tallies = [_Tally() for _ in envs]
        traces = [EpisodeTrace(scenario, seed) for seed in seeds] if on_episode else []
        results: list[EpisodeResult | None] = [None] * len(seeds)
        active = list(range(len(seeds)))
        with decision_threads():
            while active:
                actions, scenes = [], []
                for i in active:
                    scene = scene_from_env(envs[i])
                    t0 = time.perf_counter()
                    actions.append(chooser(envs[i], scene, obs[i]))
                    tallies[i].decided(scene, time.perf_counter() - t0)
                    scenes.append(scene)
                group = [envs[i] for i in active]
                steps = _step_batch(group, actions)
                for i, scene, action, (o, reward, terminated, truncated, info) in zip(
                    active, scenes, actions, steps, strict=True
                ):
                    if traces:
                        traces[i].stepped(
                            obs[i], scene, names[int(action)], reward, info["crashed"]
                        )
                    obs[i] = o
                    tallies[i].stepped(float(reward), info)
                    if terminated or truncated:
                        results[i] = tallies[i].result(info)
                        if traces:
                            traces[i].ended(info)
                active = [i for i in active if results[i] is None]
    finally:
        for env in envs:
            env.close()
    if on_episode is not None:
        for trace in traces:
            on_episode(trace)
    return [r for r in results if r is not None]


def _step_batch(envs: list[Any], actions: list[int]) -> list[Any]:
    from telldrive.driving.batched import presimulate

    presimulate(envs, actions)
    return [env.step(a) for env, a in zip(envs, actions, strict=True)]


def outcome_label(info: dict[str, Any]) -> str:
    """success, crash or timeout, from a final step's info."""
    if info.get("success"):
        return "success"
    return "crash" if info.get("crashed") else "timeout"


@dataclass
class Recording:
    """Videos of evaluated episodes (``telldrive eval --record DIR``): one file per episode,
    ``<name>-<scenario>-seed<seed>.mp4`` (or ``.gif``), in ``directory``.

    ``teacher_advice``: caption each step with the rule teacher's advice too (for a policy
    that is not the rule teacher itself)."""

    directory: Path
    name: str
    teacher_advice: bool = True
    fmt: str | None = None
    written: list[Path] = field(default_factory=list)

    def __post_init__(self) -> None:
        from telldrive.video import check_directory, encoder

        self.directory = check_directory(self.directory)
        self.fmt = self.fmt or encoder()
        self._teacher = RuleTeacher() if self.teacher_advice else None

    def start(self, env: Any, scenario: str, seed: int) -> Any:
        from telldrive.video import EpisodeVideo

        return EpisodeVideo.start(
            env, self.directory, f"{self.name}-{scenario}-seed{seed}", self.fmt
        )

    def advice(self, scene: Scene) -> str | None:
        return None if self._teacher is None else self._teacher.advise_one(scene).action


def summarize(scenario: str, policy: str, seed: int, results: list[EpisodeResult]) -> EvalSummary:
    n = len(results)
    deltas = [r.mean_delta_ttcp for r in results if r.mean_delta_ttcp is not None]
    return EvalSummary(
        scenario=scenario,
        policy=policy,
        episodes=n,
        seed=seed,
        success_rate=sum(r.success for r in results) / n,
        crash_rate=sum(r.crashed for r in results) / n,
        timeout_rate=sum(r.timed_out for r in results) / n,
        mean_return=float(np.mean([r.episode_return for r in results])),
        mean_speed=float(np.mean([r.mean_speed for r in results])),
        mean_delta_ttcp=float(np.mean(deltas)) if deltas else None,
        decision_ms=float(np.mean([r.decision_ms for r in results])),
    )


def evaluate(
    scenario: str,
    policy: str,
    episodes: int,
    seed: int = 0,
    env_config: dict[str, Any] | None = None,
    progress: Callable[[EpisodeResult], None] | None = None,
    record: Recording | None = None,
    llm: Any = None,
) -> EvalSummary:
    chooser, policy_config = make_chooser(policy, seed, llm)
    config = {**(env_config or {}), **policy_config}
    batch = MAX_BATCH if policy in STATE_ONLY else None
    results = list(
        run_episodes(scenario, chooser, episodes, seed, config, record=record, batch=batch)
    )
    for r in results:
        if progress is not None:
            progress(r)
    return summarize(scenario, policy, seed, results)
