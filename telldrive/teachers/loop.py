"""The teacher's closed loop (Algorithm 1 with the Reflective Evaluator): drive, reflect, update.

One round:

1. the teacher drives ``episodes`` sessions on fresh reflection seeds;
2. each failed or risky session is reflected on (``reflect_episode``): Omega flags its risky
   segment, the memory receives the segment's scenes with the actions taken and their outcome,
   and reflection's corrected actions; a failure (a crash, or a timeout: the task not done) also
   yields a Delta Constraint proposal, a ``ParamLesson`` for the parameter that limited the
   decision (``propose_constraint``). With ``LoopConfig.hindsight`` every failed session is
   also replayed to its point of no return (``telldrive.teachers.hindsight``), and the verified
   correction (memory source ``hindsight``) replaces the expert's;
3. the round's updates are tried one at a time on a fixed validation set of seeds, paired with
   the teacher as it stands: the memory batch first, then the proposals, most frequent first,
   until one is kept (at most ``MAX_TRIALS``). An update
   is kept when it helps (mean paired success difference > 0; >= 0 for the memory batch, which
   touches only the scenes it resembles), and rolled back otherwise, its paired difference and
   95% interval recorded. With ``LoopConfig.validation_stages`` a constraint whose difference is
   not negative and not yet significant (its interval holds 0, and some episode changed) is
   validated on more seeds, stage by stage, and decided on the last it reached: a gain of two
   or three points needs some 400 paired seeds to be seen.

The loop's state (parameters, the versioned lessons, the memory file) is a ``LoopState`` that
``save``/``load`` as JSON next to the SQLite memory, so a run resumes at the round it stopped.
Everything is seeded: the same config gives the same rounds.
"""

from __future__ import annotations

import functools
import itertools
import json
import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from telldrive.driving import action_index
from telldrive.driving.risk import omega
from telldrive.driving.scene import scene_features
from telldrive.driving.text import describe_scene
from telldrive.evaluation import EpisodeResult, EpisodeTrace, run_episodes, run_episodes_batched
from telldrive.memory import MemoryStore, StoreConfig
from telldrive.schemas import ActionName, MemoryCreate, ScenarioName, Scene
from telldrive.teachers.params import DEFAULT_PARAMS, ParamLesson, RuleParams
from telldrive.teachers.reflection import corrected_action
from telldrive.teachers.rule import YIELD_REACH, RuleTeacher, assess

logger = logging.getLogger(__name__)
_T = TypeVar("_T")

#: How far one lesson moves a parameter, and in which direction a failure moves it.
STEPS: dict[str, float] = {
    "buffer_s": 0.1,
    "zone_m": 0.5,
    "yield_speed": 0.5,
    "min_enter_ttcp_s": 0.5,
    "commit_margin_m": 0.5,
    "min_gap_m": 0.5,
    "headway_s": 0.25,
    "gap_accept": 0.1,
    "predict_margin_m": 0.25,
    "predict_speed_spread": 0.5,
}
#: Omega's defaults (the Reflective Evaluator's beta and delta, ``EngineConfig``).
BETA, DELTA = 10.0, 1.0
#: Constraint proposals tried per round, most voted first, until one is kept.
MAX_TRIALS = 3
#: How far along its direction a proposal is tried: these multiples of its step
#: (``line_search``); the best on the validation seeds is kept if it helps.
LINE_STEPS = (1, 2, 3)
#: Steps up to the riskiest one that reflection reviews.
WINDOW = 5
#: Simulated decisions that hindsight may spend on one failed episode (about 4 ms each).
HINDSIGHT_NODES = 1500


@dataclass(frozen=True)
class Outcome:
    """One episode's result, by seed."""

    seed: int
    success: bool
    crashed: bool
    steps: int

    @property
    def label(self) -> str:
        return "success" if self.success else "crash" if self.crashed else "timeout"


@dataclass
class LessonRecord:
    """A versioned update: kept or rolled back on the validation seeds."""

    version: int
    round: int
    kind: str  # "constraint" | "memory"
    text: str
    status: str  # "kept" | "rolled_back"
    paired_diff: float
    ci95: tuple[float, float]
    lesson: dict[str, Any] | None = None  # the ParamLesson
    memory_ids: list[int] = field(default_factory=list)
    #: validation seeds the decision was taken on (None: ``validation_episodes``)
    validated_on: int | None = None


@dataclass
class LoopState:
    params: RuleParams = DEFAULT_PARAMS
    lessons: list[LessonRecord] = field(default_factory=list)
    rounds_done: int = 0
    #: validation outcomes of the teacher as it stands (None: not measured yet)
    validation: list[Outcome] | None = None

    def save(self, path: Path) -> None:
        data = {
            "params": self.params.model_dump(),
            "lessons": [asdict(x) for x in self.lessons],
            "rounds_done": self.rounds_done,
            "validation": None if self.validation is None else [asdict(o) for o in self.validation],
        }
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> LoopState:
        data = json.loads(path.read_text())
        lessons = [LessonRecord(**{**x, "ci95": tuple(x["ci95"])}) for x in data["lessons"]]
        val = data["validation"]
        return cls(
            params=RuleParams.model_validate(data["params"]),
            lessons=lessons,
            rounds_done=int(data["rounds_done"]),
            validation=None if val is None else [Outcome(**o) for o in val],
        )

    def kept_texts(self) -> list[str]:
        return [x.text for x in self.lessons if x.status == "kept" and x.kind == "constraint"]


def paired(new: list[Outcome], old: list[Outcome]) -> tuple[float, tuple[float, float]]:
    """Mean paired success difference (new - old) over the same seeds, with its 95% interval."""
    assert [o.seed for o in new] == [o.seed for o in old], "paired on the same seeds"
    return mean_ci95([float(a.success) - float(b.success) for a, b in zip(new, old, strict=True)])


def mean_ci95(d: list[float]) -> tuple[float, tuple[float, float]]:
    """The mean of paired differences with its 95% interval (normal approximation)."""
    n = len(d)
    mean = sum(d) / n
    var = sum((x - mean) ** 2 for x in d) / (n - 1) if n > 1 else 0.0
    half = 1.96 * math.sqrt(var / n)
    return mean, (mean - half, mean + half)


def wilson(k: int, n: int) -> tuple[float, float]:
    """95% Wilson interval of a rate k/n."""
    if n == 0:
        return (0.0, 1.0)
    z, p = 1.96, k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


# -- driving ----------------------------------------------------------------------------------


def drive(
    teacher: Any,
    scenario: ScenarioName,
    seeds: Iterable[int],
    env_config: dict[str, Any] | None = None,
    traces: list[EpisodeTrace] | None = None,
) -> list[Outcome]:
    """The teacher (rule or predictive: anything with ``advise_one``) drives one episode per
    seed; ``traces`` receives them (in seed order) when given.

    The rule teacher decides from the scene alone (it reads its memory, never writes it), so
    the episodes are simulated as batches (``run_episodes_batched``: the same episodes and
    traces as one by one, faster). They run one by one, on the fast simulation unless the config
    names another, where the batched simulator does not apply."""

    def chooser(env: Any, scene: Scene, obs: Any) -> int:
        return action_index(env, teacher.advise_one(scene).action)

    seeds = list(seeds)
    config = dict(env_config or {})
    if config.get("simulation", "batched") == "batched":
        from telldrive.driving.batched import BatchedUnsupported

        got: list[EpisodeTrace] = []
        try:
            results = run_episodes_batched(
                scenario, chooser, seeds, config, got.append if traces is not None else None
            )
        except BatchedUnsupported:
            if "simulation" in config:
                raise
        else:
            if traces is not None:
                traces.extend(got)
            return [_outcome(seed, r) for seed, r in zip(seeds, results, strict=True)]
    config.setdefault("simulation", "fast")
    out = []
    for seed in seeds:
        one: list[EpisodeTrace] = []
        sink: Callable[[EpisodeTrace], None] | None = one.append if traces is not None else None
        (r,) = list(run_episodes(scenario, chooser, 1, seed, config, on_episode=sink))
        out.append(_outcome(seed, r))
        if traces is not None:
            traces.extend(one)
    return out


def _outcome(seed: int, r: EpisodeResult) -> Outcome:
    return Outcome(seed=seed, success=r.success, crashed=r.crashed, steps=r.steps)


# -- reflection -------------------------------------------------------------------------------


def omegas(trace: EpisodeTrace) -> list[float]:
    return [
        omega(math.inf if s.tau_min is None else s.tau_min, inf, BETA)
        for s, inf in zip(trace.scenes, trace.infractions, strict=True)
    ]


def reflect_episode(trace: EpisodeTrace, expert: RuleTeacher, episode: int) -> list[MemoryCreate]:
    """``reflect_corrections`` without the corrections' steps."""
    return reflect_corrections(trace, expert, episode)[0]


def reflect_corrections(
    trace: EpisodeTrace, expert: RuleTeacher, episode: int
) -> tuple[list[MemoryCreate], list[tuple[int, ActionName]]]:
    """Memory records of a crashed episode's risky segment: each scene with the action taken
    and its outcome (a crash), and reflection's corrected action for the step before the crash.

    Also returns the corrections as (step, action). Episodes that did not crash write nothing:
    a near miss that ended well is no mistake, and a timeout is a matter of the teacher's
    constraints (``propose_constraint``)."""
    if not trace.crashed or not trace.scenes:
        return [], []
    values = omegas(trace)
    peak = max(range(len(values)), key=lambda i: values[i])
    if values[peak] < DELTA:
        return [], []
    first = max(0, peak - WINDOW + 1)
    records = []
    for i in range(first, peak + 1):
        scene = trace.scenes[i]
        z = scene_features(scene).tolist()
        text = describe_scene(scene)
        records.append(
            MemoryCreate(
                scenario=trace.scenario,  # type: ignore[arg-type]
                z=z,
                scene_text=text,
                action=trace.actions[i],
                reasoning=f"{trace.actions[i]} here was followed by a crash at step {peak}.",
                reward=trace.rewards[i],
                crashed=True,
                omega=values[i],
                source="episode",
                seed=trace.seed,
                episode=episode,
            )
        )
    fix_step = max(first, peak - 1)
    scene = trace.scenes[fix_step]
    fix = corrected_action(expert, scene, trace.actions[fix_step])
    if fix != trace.actions[fix_step]:
        records.append(
            MemoryCreate(
                scenario=trace.scenario,  # type: ignore[arg-type]
                z=scene_features(scene).tolist(),
                scene_text=describe_scene(scene),
                action=fix,
                reasoning=(
                    f"Reflection: {trace.actions[fix_step]} at step {fix_step} led to the crash "
                    f"at step {peak}; {fix} instead."
                ),
                reward=0.0,
                crashed=False,
                omega=values[fix_step],
                source="reflection",
                seed=trace.seed,
                episode=episode,
            )
        )
        return records, [(fix_step, fix)]
    return records, []


def hindsight_record(
    trace: EpisodeTrace, env_config: dict[str, Any], episode: int, nodes: int = HINDSIGHT_NODES
) -> MemoryCreate | None:
    """The verified correction of a failed episode (a crash or a timeout) as a memory record:
    the scene of its point of no return with the action that, replayed, still reaches the exit
    (``telldrive.teachers.hindsight``); None for a success or when none was found."""
    from telldrive.teachers.hindsight import point_of_no_return

    if trace.success or not trace.scenes:
        return None
    config = {"simulation": "fast", **env_config}  # as ``drive`` simulates
    fix = point_of_no_return(trace.scenario, config, trace.seed, trace.actions, nodes)
    if fix is None:
        return None
    scene = trace.scenes[fix.step]
    ended = "crashed" if trace.crashed else "ran out of time"
    return MemoryCreate(
        scenario=trace.scenario,  # type: ignore[arg-type]
        z=scene_features(scene).tolist(),
        scene_text=describe_scene(scene),
        action=fix.action,
        reasoning=(
            f"Hindsight: the episode {ended} after {fix.taken} at step {fix.step}; replayed, "
            f"{fix.action} there still reaches the exit in {len(fix.plan)} steps."
        ),
        reward=0.0,
        crashed=False,
        omega=omegas(trace)[fix.step],
        source="hindsight",
        seed=trace.seed,
        episode=episode,
    )


def propose_constraint(trace: EpisodeTrace, params: RuleParams) -> tuple[str, int, str] | None:
    """Delta Constraint for a failed episode: (parameter, direction +1/-1, why), or None.

    A crash tightens the constraint that should have stopped the action taken just before it;
    a timeout relaxes the one that kept the ego vehicle waiting longest."""
    if trace.success or not trace.scenes:
        return None
    if trace.crashed:
        i = len(trace.scenes) - 1
        scene, taken = trace.scenes[i], trace.actions[i]
        if taken in ("turn_left", "turn_right"):
            return "gap_accept", +1, f"{taken} at step {i} ended in a crash"
        taken_for_yielding = [
            v
            for v in scene.vehicles
            if v.conflict is not None
            and v.conflict.kind == "crossing"
            and v.speed <= params.yield_speed
            and v.conflict.other_distance <= YIELD_REACH
        ]
        if taken_for_yielding:
            v = taken_for_yielding[0]
            return (
                "yield_speed",
                -1,
                (
                    f"{taken} at step {i} crashed while vehicle {v.id} ({v.speed:.1f} m/s) was "
                    "taken to yield"
                ),
            )
        asm = assess(scene, taken, params)
        kind = asm.worst_kind
        if kind is None:
            # The rules saw no conflict: the zone is longer than assumed.
            return "zone_m", +1, f"{taken} at step {i} crashed where no conflict was predicted"
        if kind == "crossing":
            return "buffer_s", +1, f"{taken} at step {i} crashed into a crossing vehicle"
        if kind == "following":
            return "headway_s", +1, f"{taken} at step {i} ran into the leader"
        return "gap_accept", +1, f"{taken} at step {i} was hit from behind"
    # Timed out: what blocked progress while the ego vehicle was slow?
    blockers: Counter[str] = Counter()
    for scene in trace.scenes:
        if scene.ego.speed > 1.0 and scene.ego.on_main_road:
            continue
        if scene.scenario == "merge" and not scene.ego.on_main_road:
            blockers["gap_accept"] += 1  # still on the ramp: gaps judged too small
            continue
        if "speed_up" not in scene.available_actions:
            continue
        asm = assess(scene, "speed_up", params)
        if asm.worst_kind == "crossing":
            slow = asm.worst_speed is not None and asm.worst_speed < params.yield_speed + 3.0
            # separation first; once none is left, the conflict zone itself is held too long
            relax = "buffer_s" if params.buffer_s > _bounds("buffer_s")[0] else "zone_m"
            blockers["yield_speed" if slow else relax] += 1
        elif asm.worst_kind == "following":
            blockers["min_gap_m"] += 1
    if not blockers:
        return None
    param, n = blockers.most_common(1)[0]
    return (
        param,
        +1 if param == "yield_speed" else -1,
        (f"timed out; {param} held the ego vehicle back for {n} slow steps"),
    )


def propose_margin(trace: EpisodeTrace, teacher: Any = None) -> tuple[str, int, str] | None:
    """Delta Constraint for a failed episode of the predictive teacher; None for a success.

    A crash: where ``teacher`` (the predictive teacher that drove) is given and the last action
    its model let through, in the steps before the crash, would not have got through the same
    model with the other drivers' desired speeds one ``predict_speed_spread`` step higher and
    lower (``speeds_explain``), the model's doubt about those speeds grows; otherwise its
    margin widens (the model let the ego vehicle pass too close). A timeout lessens the doubt
    where there is any (it kept the ego vehicle waiting), or else narrows the margin."""
    if trace.success or not trace.scenes:
        return None
    i = len(trace.scenes) - 1
    params = getattr(teacher, "params", DEFAULT_PARAMS)
    if trace.crashed:
        why = f"{trace.actions[i]} at step {i} ended in a crash"
        if teacher is not None and (found := speeds_explain(trace, teacher)) is not None:
            j, spread = found
            why += (
                f"; {trace.actions[j]} at step {j} got through the model of that scene as "
                f"assumed, not with the other drivers' desired speeds {spread:g} m/s off"
            )
            return "predict_speed_spread", +1, why
        return "predict_margin_m", +1, why
    slow = sum(s.ego.speed <= 1.0 for s in trace.scenes)
    if params.predict_speed_spread > 0:
        why = f"timed out; the ego vehicle stood for {slow} steps while doubting speeds"
        return "predict_speed_spread", -1, why
    return "predict_margin_m", -1, f"timed out; the ego vehicle stood for {slow} steps"


def speeds_explain(trace: EpisodeTrace, teacher: Any) -> tuple[int, float] | None:
    """Where the predictive teacher's doubt about desired speeds would have refused what
    ``trace`` did before its crash: the latest of the last ``WINDOW`` steps whose action got
    through the teacher's model of that step's scene as assumed, but not through the same
    model with every other driver's desired speed the next ``predict_speed_spread`` step
    (above the teacher's) higher and lower; (that step, that spread), or None where there is
    none (or the spread is at its bound)."""
    from telldrive.driving.actions import action_names
    from telldrive.teachers.hindsight import Budget, search

    old = teacher.params.predict_speed_spread
    spread = step_value("predict_speed_spread", old, +1)
    if spread == old or trace.scenario not in teacher.scenarios:
        return None
    h, slack = teacher.horizon, teacher.max_slack
    for i in range(len(trace.scenes) - 1, max(len(trace.scenes) - 1 - WINDOW, -1), -1):
        model = teacher.model(trace.scenes[i])
        names = action_names(model)
        if trace.actions[i] not in names:
            continue
        root = [names.index(trace.actions[i])]
        if search(model, Budget(teacher.nodes), slack, horizon=h, root=root) is None:
            continue  # the model as assumed saw no way through either: decided earlier
        variants = teacher.variants(model, spread)
        if search(variants, Budget(teacher.nodes), slack, horizon=h, root=root) is None:
            return i, spread
        return None  # the latest step the model let through: the doubt would not have helped
    return None


def _bounds(param: str) -> tuple[float, float]:
    meta = RuleParams.model_fields[param].metadata
    lo = next(m.ge for m in meta if hasattr(m, "ge"))
    hi = next(m.le for m in meta if hasattr(m, "le"))
    return lo, hi


def step_value(param: str, old: float, sign: int, steps: int = 1) -> float:
    """``old`` moved ``steps`` ``STEPS`` steps in direction ``sign``, within the parameter's
    bounds."""
    lo, hi = _bounds(param)
    return round(min(max(old + sign * steps * STEPS[param], lo), hi), 6)


def line_search(lesson: ParamLesson, steps: Iterable[int] = LINE_STEPS) -> list[ParamLesson]:
    """The lesson's change at each multiple of its step along its direction (``LINE_STEPS``),
    the bounds permitting: reflection says which way a parameter should move, validation how
    far. The one-step lesson comes first; duplicates a bound produces are left out."""
    sign = 1 if lesson.value > lesson.previous else -1
    out, seen = [], {lesson.previous}
    for k in steps:
        value = step_value(lesson.param, lesson.previous, sign, k)
        if value in seen:
            continue
        seen.add(value)
        out.append(lesson.model_copy(update={"value": value}))
    return out


def candidate_lessons(
    scenario: ScenarioName,
    proposals: list[tuple[str, int, str, int]],
    params: RuleParams,
    rolled_back: Iterable[dict[str, Any]],
    round_: int,
    sessions: int,
) -> list[ParamLesson]:
    """Lessons from (parameter, direction, why, episode) proposals, most voted first.

    A step already rolled back from the parameter's current value is not proposed again, nor
    one that a bound stops."""
    votes: Counter[tuple[str, int]] = Counter()
    why: dict[tuple[str, int], tuple[str, int]] = {}
    for param, sign, reason, episode in proposals:
        votes[(param, sign)] += 1
        why.setdefault((param, sign), (reason, episode))
    tried = {
        (x["param"], 1 if x["value"] > x["previous"] else -1)
        for x in rolled_back
        if x["previous"] == getattr(params, x["param"])
    }
    out = []
    for (param, sign), n in votes.most_common():
        if (param, sign) in tried:
            continue  # the same step from the same value was already rolled back
        old = getattr(params, param)
        value = step_value(param, old, sign)
        if value == old:
            continue
        reason, episode = why[(param, sign)]
        out.append(
            ParamLesson(
                scenario=scenario,
                param=param,
                value=value,
                previous=old,
                reason=f"{n} of {sessions} sessions in round {round_} failed this way; e.g. "
                f"episode {episode}: {reason}",
                round=round_,
                episode=episode,
            )
        )
    return out


# -- the loop ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopConfig:
    scenario: ScenarioName
    env_config: dict[str, Any] = field(default_factory=dict)
    episodes: int = 100  # per round, on reflection seeds
    validation_episodes: int = 100
    #: Larger validation sizes (ascending, each above ``validation_episodes``) that an
    #: undecided constraint goes on to: not negative, not significant, some episode changed.
    #: Empty: every update is decided on ``validation_episodes``, as before 2026-12-25
    validation_stages: tuple[int, ...] = ()
    reflect_seed: int = 100_000
    validation_seed: int = 200_000
    closed: bool = True  # False: the ablation (no memory writes, no lessons)
    memory_capacity: int = 100
    #: Replay each failed session (crash or timeout) to its point of no return and write the
    #: verified correction to memory (``hindsight_record``), instead of the expert's action
    hindsight: bool = False
    #: The multiples of a proposal's step that are validated (``line_search``); ``(1,)``: one
    #: step per proposal, as before 2026-12-22
    line_steps: tuple[int, ...] = LINE_STEPS
    #: The teacher in the loop: ``rule``, or ``predictive`` (``telldrive.teachers.predictive``,
    #: which searches where it applies, the rule teacher elsewhere; its failures there propose
    #: ``predict_margin_m``)
    teacher: Literal["rule", "predictive"] = "rule"
    #: Processes that drive the loop's sessions (reflection, validation, ``TeacherLoop.drive``),
    #: each a contiguous share of the seeds: the same outcomes, traces and memory hit counts as
    #: one process (the episodes are independent), in less wall time. The workers are spawned,
    #: so a script that drives with them needs the ``if __name__ == "__main__":`` guard
    workers: int = 1

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1; got {self.workers}")
        sizes = (self.validation_episodes, *self.validation_stages)
        if any(b <= a for a, b in itertools.pairwise(sizes)):
            raise ValueError(
                f"validation_stages must ascend above validation_episodes "
                f"({self.validation_episodes}); got {list(self.validation_stages)}"
            )


def _make_teacher(
    config: LoopConfig, params: RuleParams, store: MemoryStore | None, lessons: list[str]
) -> Any:
    """The loop's teacher with these parameters, memory and kept lessons' texts; the loop
    off: the same teacher with its defaults and no memory."""
    closed = config.closed
    rule = RuleTeacher(params=params, memory=store, lessons=lessons) if closed else RuleTeacher()
    if config.teacher == "rule":
        return rule
    from telldrive.teachers.predictive import PredictiveTeacher

    return PredictiveTeacher(
        env_config=config.env_config,
        fallback=rule,
        params=rule.params,
        memory=store if closed else None,
    )


def _drive_share(
    config: LoopConfig,
    store_config: StoreConfig,
    params: RuleParams,
    lessons: list[str],
    seeds: list[int],
    want_traces: bool,
) -> tuple[list[Outcome], list[EpisodeTrace] | None, dict[int, tuple[int, float]]]:
    """A worker's share of ``TeacherLoop.drive``: its outcomes, traces and the hit counts its
    searches made, which it hands over instead of writing."""
    store = MemoryStore(store_config).open()
    try:
        traces: list[EpisodeTrace] | None = [] if want_traces else None
        teacher = _make_teacher(config, params, store, lessons)
        out = drive(teacher, config.scenario, seeds, config.env_config, traces)
        return out, traces, store.take_hits()
    finally:
        store.close()


def _read_drive_log(
    path: Path,
) -> dict[str, tuple[list[Outcome], dict[int, tuple[int, float]]]]:
    """``TeacherLoop.drive_log``'s drives by key; a last line cut off by a crash is ignored."""
    drives = {}
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut off mid-write
        outcomes = [Outcome(seed, bool(s), bool(c), n) for seed, s, c, n in row["outcomes"]]
        hits = {int(rid): (n, t) for rid, (n, t) in row["hits"].items()}
        drives[row["key"]] = (outcomes, hits)
    return drives


def _append_drive_log(
    path: Path, key: str, outcomes: list[Outcome], hits: dict[int, tuple[int, float]]
) -> None:
    """Append one drive to the log, compactly: [seed, success, crashed, steps] per episode."""
    import os

    row = {
        "key": key,
        "outcomes": [[o.seed, int(o.success), int(o.crashed), o.steps] for o in outcomes],
        "hits": {str(rid): [n, t] for rid, (n, t) in hits.items()},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    torn = False  # a last line cut off mid-write is ended first, so that it spoils no other
    if path.exists() and path.stat().st_size:
        with path.open("rb") as f:
            f.seek(-1, os.SEEK_END)
            torn = f.read(1) != b"\n"
    with path.open("a") as f:
        f.write(("\n" if torn else "") + json.dumps(row, separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _contiguous_shares(items: list[_T], n: int) -> list[list[_T]]:
    """``items`` cut into ``n`` contiguous shares of nearly equal size, in order."""
    cuts = [len(items) * i // n for i in range(n + 1)]
    return [items[a:b] for a, b in itertools.pairwise(cuts)]


def _hindsight_share(
    env_config: dict[str, Any], jobs: list[tuple[EpisodeTrace, int]]
) -> list[MemoryCreate | None]:
    """A worker's share of ``TeacherLoop.hindsight``: each failed session's record, or None."""
    return [hindsight_record(trace, env_config, episode) for trace, episode in jobs]


@dataclass(frozen=True)
class _Round:
    """One round as its updates see it: its index, the episodes driven, the summary they add
    to, and where their decisions are logged."""

    index: int
    traces: list[EpisodeTrace]
    summary: dict[str, Any]
    log: Callable[[str], None]


class TeacherLoop:
    """Rounds of drive -> reflect -> validate -> keep or roll back, resumable from ``root``."""

    def __init__(self, config: LoopConfig, root: Path, drive_log: Path | None = None) -> None:
        self.config = config
        self.root = root
        #: ``drive_log``: an append-only record of the drives made (outcomes and hit counts,
        #: keyed by what decides them), so that a round cut off mid-way and run again drives
        #: only what it had not driven yet (``TeacherLoop.drive``)
        self.drive_log = drive_log
        self._drives: dict[str, tuple[list[Outcome], dict[int, tuple[int, float]]]] = {}
        if drive_log is not None and drive_log.exists():
            self._drives = _read_drive_log(drive_log)
        root.mkdir(parents=True, exist_ok=True)
        self.state_path = root / "loop_state.json"
        self.state = LoopState.load(self.state_path) if self.state_path.exists() else LoopState()
        self.store = MemoryStore(
            StoreConfig(
                db_path=str(root / "memory.sqlite3"),
                capacity=config.memory_capacity,
                synchronous="NORMAL",
            )
        ).open()
        self.expert = RuleTeacher()
        self._pool: Any = None  # the worker processes of ``drive``, started when first needed

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        self.store.close()

    @property
    def searches(self) -> bool:
        """Whether the loop's teacher decides by search in its scenario (the predictive one)."""
        from telldrive.teachers.predictive import SCENARIOS

        return self.config.teacher == "predictive" and self.config.scenario in SCENARIOS

    def teacher(self, params: RuleParams | None = None) -> Any:
        """The teacher as the loop stands (``params`` instead of its own: a trial); the loop
        off: the same teacher with its defaults and no memory."""
        return _make_teacher(
            self.config, params or self.state.params, self.store, self.state.kept_texts()
        )

    def drive(
        self,
        seeds: Iterable[int],
        params: RuleParams | None = None,
        traces: list[EpisodeTrace] | None = None,
    ) -> list[Outcome]:
        """``drive`` with the teacher as the loop stands (or with ``params``: a trial), on
        ``config.workers`` processes: the first share of the seeds here, the others each in a
        worker with its own connection to the memory file, their hit counts added to this
        store's. The outcomes, traces and hit counts are those of one process.

        With a ``drive_log``, a drive without traces that was made before with the same key
        (the seeds, the parameters, the kept lessons, the memory's records and the config) is
        not driven again: its outcomes and its hit counts come from the log (the teacher is
        deterministic). A new one is appended to the log."""
        seeds = list(seeds)
        if self.drive_log is None or traces is not None or not seeds:
            return self._drive(seeds, params, traces)
        key = self._drive_key(seeds, params)
        if (done := self._drives.get(key)) is not None:
            outcomes, hits = done
            self.store.add_hits(hits)
            return list(outcomes)
        pending = self.store.take_hits()  # set aside: this drive's own counts are logged
        try:
            out = self._drive(seeds, params, None)
        finally:
            hits = self.store.take_hits()
            self.store.add_hits(pending)
            self.store.add_hits(hits)
        self._drives[key] = (list(out), hits)
        _append_drive_log(self.drive_log, key, out, hits)
        return out

    def _drive_key(self, seeds: list[int], params: RuleParams | None) -> str:
        """What a drive's outcomes depend on: the config (its worker count aside), the
        teacher's parameters and kept lessons, its memory's records, and the seeds."""
        import hashlib

        config = {k: v for k, v in asdict(self.config).items() if k != "workers"}
        what = {
            "config": config,
            "params": (params or self.state.params).model_dump(mode="json"),
            "lessons": self.state.kept_texts(),
            "memory": self._memory_fingerprint(),
            "seeds": seeds,
        }
        return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()

    def _drive(
        self,
        seeds: list[int],
        params: RuleParams | None,
        traces: list[EpisodeTrace] | None,
    ) -> list[Outcome]:
        c = self.config
        if c.workers == 1 or len(seeds) < 2:
            return drive(self.teacher(params), c.scenario, seeds, c.env_config, traces)
        n = min(c.workers, len(seeds))
        shares = _contiguous_shares(seeds, n)
        job = (c, self.store.config, params or self.state.params, self.state.kept_texts())
        futures = [
            self._submit(_drive_share, *job, share, traces is not None) for share in shares[1:]
        ]
        mine: list[EpisodeTrace] | None = [] if traces is not None else None
        out = drive(self.teacher(params), c.scenario, shares[0], c.env_config, mine)
        theirs = [
            self._share_result(f, share, params, traces is not None)
            for f, share in zip(futures, shares[1:], strict=True)
        ]
        for outcomes, _, hits in theirs:
            out += outcomes
            self.store.add_hits(hits)
        if traces is not None:
            traces.extend(mine or [])
            for _, got, _ in theirs:
                traces.extend(got or [])
        return out

    def _submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` on the worker pool, started when first needed, and started again if
        one of its processes died since it was last used."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        def start() -> Any:
            ctx = multiprocessing.get_context("spawn")  # no inherited SQLite connections
            return ProcessPoolExecutor(self.config.workers - 1, mp_context=ctx)

        if self._pool is None:
            self._pool = start()
        try:
            return self._pool.submit(fn, *args)
        except BrokenProcessPool:
            logger.warning("the teacher loop's worker pool was broken; starting a new one")
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = start()
            return self._pool.submit(fn, *args)

    def _collect(self, future: Any, redo: Callable[[], _T], what: str) -> _T:
        """A worker's result, or, where its process died (killed, out of memory), ``redo()``
        here: the work is deterministic (and a dead worker wrote no hit counts), so the result is
        that of one process. The broken pool is dropped; the next use starts a new one."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            result: _T = future.result()
            return result
        except BrokenProcessPool:
            logger.warning("a teacher-loop worker died; %s in this process", what)
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
            return redo()

    def _share_result(
        self, future: Any, share: list[int], params: RuleParams | None, want_traces: bool
    ) -> tuple[list[Outcome], list[EpisodeTrace] | None, dict[int, tuple[int, float]]]:
        """A worker's share of ``drive``, driven here if the worker died."""

        def redo() -> tuple[list[Outcome], list[EpisodeTrace] | None, dict[int, tuple[int, float]]]:
            traces: list[EpisodeTrace] | None = [] if want_traces else None
            c = self.config
            out = drive(self.teacher(params), c.scenario, share, c.env_config, traces)
            return out, traces, {}

        what = f"its {len(share)} seeds ({share[0]}-{share[-1]}) are driven"
        return self._collect(future, redo, what)

    def hindsight(self, traces: list[EpisodeTrace], first: int) -> list[MemoryCreate]:
        """``hindsight_record`` of every failed session of a round (episode numbers from
        ``first``), in order, its replays on ``config.workers`` processes: contiguous shares of
        the failures, the first here. The records are those of one process."""
        c = self.config
        jobs = [(tr, first + k) for k, tr in enumerate(traces) if not tr.success and tr.scenes]
        n = min(c.workers, len(jobs))
        if n < 2:
            return [r for r in _hindsight_share(c.env_config, jobs) if r is not None]
        shares = _contiguous_shares(jobs, n)
        futures = [self._submit(_hindsight_share, c.env_config, share) for share in shares[1:]]
        out = _hindsight_share(c.env_config, shares[0])
        for future, share in zip(futures, shares[1:], strict=True):
            redo = functools.partial(_hindsight_share, c.env_config, share)
            out += self._collect(future, redo, f"its {len(share)} hindsight replays run")
        return [r for r in out if r is not None]

    def _validation_seeds(self, n: int | None = None, start: int = 0) -> range:
        c = self.config
        return range(
            c.validation_seed + start,
            c.validation_seed + (c.validation_episodes if n is None else n),
        )

    def validate(
        self,
        params: RuleParams | None = None,
        n: int | None = None,
        done: list[Outcome] | None = None,
    ) -> list[Outcome]:
        """The outcomes of the teacher as it stands (with ``params``: a trial) on the first ``n``
        validation seeds (default ``validation_episodes``); ``done``: its outcomes on the first
        of them already, which are kept and not driven again."""
        done = list(done or [])
        return done + self.drive(self._validation_seeds(n, start=len(done)), params)

    def run_round(self, log: Callable[[str], None] = print) -> dict[str, Any]:
        """One round; returns what it did. A loop-off round only drives."""
        c, st = self.config, self.state
        r = st.rounds_done
        seeds = range(c.reflect_seed + r * c.episodes, c.reflect_seed + (r + 1) * c.episodes)
        traces: list[EpisodeTrace] = []
        outcomes = self.drive(seeds, traces=traces)
        driven = Counter(o.label for o in outcomes)
        rnd = _Round(r, traces, {"round": r, "driven": driven, "updates": []}, log)
        if c.closed:
            self._memory_update(rnd)
            self._constraint_update(rnd)
        st.rounds_done = r + 1
        st.save(self.state_path)
        return rnd.summary

    def _baseline(self, n: int | None = None) -> list[Outcome]:
        """Validation outcomes of the teacher as it stands on the first ``n`` validation seeds
        (default ``validation_episodes``), those not yet measured driven when first needed."""
        n = self.config.validation_episodes if n is None else n
        have = self.state.validation or []
        if len(have) < n:
            self.state.validation = self.validate(None, n, have)
        return (self.state.validation or [])[:n]

    def fingerprint(self) -> str:
        """What the teacher's decisions depend on: its parameters and its memory's records (hit
        counts aside). Equal fingerprints give equal driving."""
        import hashlib

        h = hashlib.sha256(self.state.params.model_dump_json().encode())
        for row in self._memory_rows():
            h.update(row)
        return h.hexdigest()

    def _memory_fingerprint(self) -> str:
        """The memory's records as the teacher reads them (hit counts aside), hashed."""
        import hashlib

        h = hashlib.sha256()
        for row in self._memory_rows():
            h.update(row)
        return h.hexdigest()

    def _memory_rows(self) -> Iterator[bytes]:
        offset = 0
        while True:
            page = self.store.list_memories(self.config.scenario, 500, offset)
            for m in page.items:
                yield f"{m.id}|{m.action}|{m.crashed}|{m.source}|{m.z}".encode()
            offset += len(page.items)
            if not page.items or offset >= page.total:
                return

    def _version(self) -> int:
        return len(self.state.lessons) + 1

    def _record_update(
        self,
        rnd: _Round,
        kind: str,
        text: str,
        keep: bool,
        diff: float,
        ci: tuple[float, float],
        what: str,
        **extra: Any,
    ) -> None:
        """Version an update of round ``rnd``, kept or rolled back on its paired difference, into
        the state and the round's summary; log the decision about ``what``."""
        status = "kept" if keep else "rolled_back"
        record = LessonRecord(self._version(), rnd.index, kind, text, status, diff, ci, **extra)
        self.state.lessons.append(record)
        rnd.summary["updates"].append(record)
        rnd.log(
            f"round {rnd.index}: {what}: paired {diff:+.3f} [{ci[0]:+.3f}, {ci[1]:+.3f}] -> "
            f"{'kept' if keep else 'rolled back'}"
        )

    def _memory_update(self, rnd: _Round) -> None:
        st, traces, first = self.state, rnd.traces, rnd.index * self.config.episodes
        records = [
            rec
            for k, tr in enumerate(traces)
            for rec in reflect_episode(tr, self.expert, episode=first + k)
            if not (self.config.hindsight and rec.source == "reflection")
        ]
        crashes = f"from {sum(t.crashed for t in traces)} crashes"
        text = f"{len(records)} memory records {crashes}"
        if self.config.hindsight:
            found = self.hindsight(traces, first)
            failed = sum(not t.success for t in traces)
            text = (
                f"{len(records) + len(found)} memory records: {len(records)} {crashes}, "
                f"{len(found)} hindsight corrections ({failed} failures replayed)"
            )
            records += found
        if not records:
            return
        baseline = self._baseline()  # before the records change the teacher
        written = self.store.add(records)
        ids = [w.id for w in written.results if w.status != "evicted"]
        new = self.validate()
        diff, ci = paired(new, baseline)
        keep = diff >= 0
        if keep:
            st.validation = new
        else:
            created = [w.id for w in written.results if w.status == "created"]
            for rid in created:
                self.store.delete(rid)
        self._record_update(rnd, "memory", text, keep, diff, ci, what=text, memory_ids=ids)

    def _constraint_update(self, rnd: _Round) -> None:
        st, traces, r = self.state, rnd.traces, rnd.index
        teacher = self.teacher()  # the teacher that drove the round, for the diagnosis
        proposals = [
            (*p, r * self.config.episodes + k)
            for k, tr in enumerate(traces)
            if (
                p := propose_margin(tr, teacher)
                if self.searches
                else propose_constraint(tr, st.params)
            )
            is not None
        ]
        rolled_back = [x.lesson for x in st.lessons if x.lesson and x.status == "rolled_back"]
        found = candidate_lessons(
            self.config.scenario, proposals, st.params, rolled_back, r, len(traces)
        )
        for trials, proposal in enumerate(found, start=1):
            baseline = self._baseline()
            tried = []
            for lesson in line_search(proposal, self.config.line_steps):
                new = self.validate(lesson.apply(st.params))
                tried.append((lesson, new, *paired(new, baseline)))
            if not tried:
                continue
            # the best step on the validation seeds; a tie goes to the smaller change
            best = max(range(len(tried)), key=lambda i: (tried[i][2], -i))
            tried[best] = self._staged(rnd, *tried[best], baseline)
            keep = tried[best][2] > 0
            for i, (lesson, new, diff, ci) in enumerate(tried):
                kept = keep and i == best
                if kept:
                    st.params, st.validation = lesson.apply(st.params), new
                self._record_update(
                    rnd,
                    "constraint",
                    lesson.text(),
                    kept,
                    diff,
                    ci,
                    what=f"{lesson.param} {lesson.previous:g} -> {lesson.value:g}",
                    lesson=lesson.model_dump(),
                    validated_on=len(new),
                )
            if keep or trials >= MAX_TRIALS:
                break  # one kept constraint per round

    def _staged(
        self,
        rnd: _Round,
        lesson: ParamLesson,
        new: list[Outcome],
        diff: float,
        ci: tuple[float, float],
        baseline: list[Outcome],
    ) -> tuple[ParamLesson, list[Outcome], float, tuple[float, float]]:
        """A constraint's validation carried on through ``validation_stages`` while it is
        undecided: its difference not negative, its interval holding 0, and some episode's
        success changed. Returns the trial as validated last."""
        for size in self.config.validation_stages:
            changed = any(a.success != b.success for a, b in zip(new, baseline, strict=True))
            if size <= len(new) or diff < 0 or ci[0] > 0 or not changed:
                break
            rnd.log(
                f"round {rnd.index}: {lesson.param} {lesson.previous:g} -> {lesson.value:g}: "
                f"paired {diff:+.3f} [{ci[0]:+.3f}, {ci[1]:+.3f}] on {len(new)} seeds, "
                f"undecided -> {size} seeds"
            )
            baseline = self._baseline(size)
            new = self.validate(lesson.apply(self.state.params), size, new)
            diff, ci = paired(new, baseline)
        return lesson, new, diff, ci
