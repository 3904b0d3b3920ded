"""How each method trains and is evaluated inside a cell (one process per cell).

Every method ends with the same evaluation: ``telldrive.evaluation.run_episodes`` on episodes
``eval.seed + k``, greedy policy, the same metrics; curve points use ``eval.curve_episodes``
episodes ``eval.curve_seed + k`` (never test episodes: la-ppo reflects on its curve episodes)
every ``eval.every`` env steps (our Trainer: after the first update past it).

Resume: our methods restart from ``run/checkpoints/last`` (``Trainer.resume``, exact); the SB3
methods save their model (and DQN its replay buffer) with every curve point and continue from
the last one with ``reset_num_timesteps=False`` (the schedules continue; the RNG streams and the
episodes in progress do not, so a resumed SB3 cell is not bit-identical to an uninterrupted one).
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from telldrive.evaluation import MAX_BATCH, Chooser, EpisodeResult, run_episodes, summarize
from telldrive.experiments.config import TeacherConfig

#: Called with (env steps done, phase) as a cell advances.
Report = Callable[[int, str], None]
#: A cell worker's exit codes: done, failed, interrupted (checkpoint kept), busy (locked).
DONE, FAILED, INTERRUPTED, BUSY = 0, 1, 3, 4


class Interrupted(Exception):
    """The cell was asked to stop (SIGINT/SIGTERM); its last checkpoint stands."""


class Stop:
    """Set by the worker's signal handler; checked between env steps and episodes (an
    evaluation simulated as one batch checks it when it has ended)."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def set(self) -> None:
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def check(self) -> None:
        if self.event.is_set():
            raise Interrupted()


def evaluate(
    spec: dict[str, Any],
    chooser: Chooser,
    episodes: int,
    stop: Stop,
    label: str,
    *,
    curve: bool = False,
    heldout: bool = False,
    batch: int | None = None,
) -> dict[str, Any]:
    """The final test (episodes ``eval.seed + k``), with ``heldout`` the same seeds on the
    held-out traffic (``spec["heldout_config"]``), or, with ``curve``, a curve point
    (``eval.curve_seed + k``, never test episodes). A final test also keeps each episode's
    outcome in order (``outcomes``: s success, c crash, t timeout), for paired comparisons.

    With ``batch`` (for a chooser whose decision for an env depends on that env's episode
    alone), up to ``batch`` episodes are simulated as one batch: the same episodes, faster
    (``telldrive.evaluation.run_episodes``)."""
    results: list[EpisodeResult] = []
    ev = spec["eval"]
    seed = ev["curve_seed"] if curve else ev["seed"]
    env = spec["heldout_config"] if heldout else spec["env_config"]
    for r in run_episodes(spec["scenario"], chooser, episodes, seed, env, batch=batch):
        results.append(r)
        stop.check()
    out = summarize(spec["scenario"], label, seed, results).as_dict()
    if not curve:
        out["outcomes"] = "".join(outcome_letter(r) for r in results)
    return out


def outcome_letter(r: EpisodeResult) -> str:
    return "s" if r.success else "c" if r.crashed else "t"


def final_tests(
    spec: dict[str, Any], chooser: Chooser, stop: Stop, label: str, batch: int | None = None
) -> dict[str, Any]:
    """The final test and, where the spec asks for it, the held-out one: ``{"final": ...,
    "heldout": ...}`` (a spec from before held-out traffic has neither key: no held-out).
    ``batch`` as in ``evaluate``."""
    ev = spec["eval"]
    out = {"final": evaluate(spec, chooser, ev["episodes"], stop, label, batch=batch)}
    if ev.get("heldout_episodes") and "heldout_config" in spec:
        out["heldout"] = evaluate(
            spec, chooser, ev["heldout_episodes"], stop, label, heldout=True, batch=batch
        )
    return out


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def curve_point(step: int, summary: dict[str, Any]) -> dict[str, Any]:
    keep = ("success_rate", "crash_rate", "mean_return", "mean_speed", "mean_delta_ttcp")
    return {"step": step, **{k: summary.get(k) for k in keep}}


# -- ours: la-ppo, a-ppo, v-ppo --------------------------------------------------------------


def run_ours(cell_dir: Path, spec: dict[str, Any], report: Report, stop: Stop) -> dict[str, Any]:
    from telldrive.evaluation import policy_chooser
    from telldrive.experiments.teachers import make_teacher
    from telldrive.rl import TrainConfig
    from telldrive.rl.trainer import Trainer

    cfg = TrainConfig.model_validate(spec["train_config"])
    run = cell_dir / "run"
    teacher: Any = None
    extra: dict[str, Any] = {}
    if "teacher" in spec and spec["teacher"]["backend"] == "openai":
        teacher = make_teacher(TeacherConfig.model_validate(spec["teacher"]))
        extra["teacher"] = TeacherConfig.model_validate(spec["teacher"]).label
    elif cfg.algo == "la-ppo":
        extra["teacher"] = cfg.teacher
    try:
        if (run / "checkpoints" / "last" / "meta.json").exists():
            trainer = Trainer.resume(run, progress=False, teacher=teacher)
        else:
            trainer = Trainer(cfg, run, teacher=teacher, progress=False)
        start = trainer.state.global_step
        report(start, "train")
        done = threading.Event()

        def poll() -> None:  # the Trainer's loop is not ours to hook: watch its state
            while not done.wait(1.0):
                report(trainer.state.global_step, "train")

        watcher = threading.Thread(target=poll, daemon=True)
        watcher.start()
        t0 = time.perf_counter()
        try:
            state = trainer.train()
        finally:
            done.set()
            watcher.join()
        train_s = time.perf_counter() - t0
        if state.global_step < cfg.steps or stop:
            raise Interrupted()
        report(state.global_step, "eval")
        curve = _trainer_curve(run / "log.jsonl")
        if teacher is not None and hasattr(teacher, "stats"):
            extra["teacher_stats"] = teacher.stats()
        # the run's own env (a run resumed from before the ego_state default keeps its layout)
        spec = {**spec, "env_config": trainer.cfg.env_config}
        tests = final_tests(spec, policy_chooser(trainer.policy), stop, cfg.algo, MAX_BATCH)
    finally:
        if teacher is not None and hasattr(teacher, "close"):
            teacher.close()
    return {
        **tests,
        "curve": curve,
        "steps": state.global_step,
        "resumed_from": start or None,
        "train_s": train_s,
        "train_total_s": state.elapsed_s,
        **extra,
    }


def _trainer_curve(log: Path) -> list[dict[str, Any]]:
    by_step: dict[int, dict[str, Any]] = {}
    for line in log.read_text().splitlines():
        r = json.loads(line)
        if r.get("type") == "eval":
            by_step[int(r["step"])] = curve_point(int(r["step"]), r)
    return [by_step[s] for s in sorted(by_step)]


# -- Stable-Baselines3: dqn, a2c, recurrent-ppo -------------------------------------------------


def sb3_chooser(model: Any, recurrent: bool) -> Chooser:
    """The model's greedy action. A recurrent model keeps an LSTM state per env, started
    afresh at each episode's first step, so that episodes simulated as one batch each see
    their own history alone."""
    states: dict[int, Any] = {}

    def choose(env: Any, scene: Any, obs: Any) -> int:
        if not recurrent:
            action, _ = model.predict(obs, deterministic=True)
            return int(action)
        raw = env.unwrapped
        start = float(raw.time) == 0.0
        state = None if start else states.get(id(raw))
        action, states[id(raw)] = model.predict(
            obs, state=state, episode_start=np.array([start]), deterministic=True
        )
        return int(action)

    return choose


def _sb3_model(spec: dict[str, Any], venv: Any) -> Any:
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C, DQN
    from stable_baselines3.common.utils import LinearSchedule

    params = dict(spec["params"])
    net_arch = params.pop("net_arch")
    common = {"seed": spec["seed"], "device": "cpu", "verbose": 0}
    method = spec["method"]
    if method == "dqn":
        return DQN("MlpPolicy", venv, policy_kwargs={"net_arch": net_arch}, **params, **common)
    if method == "a2c":
        return A2C("MlpPolicy", venv, policy_kwargs={"net_arch": net_arch}, **params, **common)
    lstm = params.pop("lstm_hidden_size")
    clip = LinearSchedule(params.pop("clip_range"), 0.0, 1.0)
    return RecurrentPPO(
        "MlpLstmPolicy",
        venv,
        clip_range=clip,
        policy_kwargs={"net_arch": net_arch, "lstm_hidden_size": lstm},
        **params,
        **common,
    )


def _sb3_class(method: str) -> Any:
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C, DQN

    return {"dqn": DQN, "a2c": A2C, "recurrent-ppo": RecurrentPPO}[method]


def _make_vec_env(spec: dict[str, Any]) -> Any:
    from telldrive.experiments.sb3_envs import sb3_vec_env

    return sb3_vec_env(spec["scenario"], spec["env_config"], int(spec["num_envs"]), spec["seed"])


def latest_sb3_checkpoint(cell_dir: Path) -> Path | None:
    pointer = cell_dir / "sb3" / "LATEST"
    if not pointer.exists():
        return None
    path = cell_dir / "sb3" / pointer.read_text().strip()
    return path if (path / "state.json").exists() else None


def sb3_env_of(spec: dict[str, Any], ckpt: Path | None) -> dict[str, Any]:
    """The spec with the env its checkpoint was trained on: a cell saved before ``ego_state``
    became the default names no ``ego_state`` and has the Kinematics rows alone."""
    env = spec["env_config"]
    if ckpt is None or "ego_state" in env:
        return spec
    from stable_baselines3.common.save_util import load_from_zip_file

    from telldrive.driving.observation import observation_shape

    data, _, _ = load_from_zip_file(ckpt / "model.zip", device="cpu")
    shape = getattr((data or {}).get("observation_space"), "shape", None)
    if shape == observation_shape(spec["scenario"], ego_state=False):
        return {**spec, "env_config": {**env, "ego_state": False}}
    return spec


def _save_sb3(cell_dir: Path, model: Any, state: dict[str, Any]) -> None:
    root = cell_dir / "sb3"
    name = f"ckpt-{state['step']:09d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.save(tmp / "model.zip")
    if hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
    (tmp / "state.json").write_text(json.dumps(state))
    shutil.rmtree(root / name, ignore_errors=True)
    os.replace(tmp, root / name)
    atomic_write(root / "LATEST", name)
    for old in root.glob("ckpt-*"):
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)


def run_sb3(cell_dir: Path, spec: dict[str, Any], report: Report, stop: Stop) -> dict[str, Any]:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from telldrive.rl.trainer import derive_seed

    torch.set_num_threads(1)
    method, steps, every = spec["method"], int(spec["steps"]), int(spec["eval"]["every"])
    recurrent = method == "recurrent-ppo"
    ckpt = latest_sb3_checkpoint(cell_dir)
    spec = sb3_env_of(spec, ckpt)
    venv = _make_vec_env(spec)
    state: dict[str, Any] = {"step": 0, "last_eval": 0, "curve": [], "train_s": 0.0}
    if ckpt is None:
        model = _sb3_model(spec, venv)
    else:
        state = json.loads((ckpt / "state.json").read_text())
        model = _sb3_class(method).load(ckpt / "model.zip", env=venv, device="cpu")
        if (ckpt / "replay_buffer.pkl").exists():
            model.load_replay_buffer(ckpt / "replay_buffer.pkl")
        model.set_random_seed(derive_seed(spec["seed"], state["step"]) % 2**31)
    start = int(model.num_timesteps)
    report(start, "train")
    clock = {"t": time.perf_counter(), "train_s": float(state["train_s"])}

    def point() -> None:
        """A curve point at the current step, then a checkpoint with it."""
        now = time.perf_counter()
        clock["train_s"] += now - clock["t"]
        step = int(model.num_timesteps)
        summary = evaluate(
            spec,
            sb3_chooser(model, recurrent),
            spec["eval"]["curve_episodes"],
            stop,
            method,
            curve=True,
            batch=MAX_BATCH,
        )
        state.update(step=step, last_eval=step, train_s=clock["train_s"])
        state["curve"].append(curve_point(step, summary))
        _save_sb3(cell_dir, model, state)
        clock["t"] = time.perf_counter()

    class CellCallback(BaseCallback):
        def _on_rollout_start(self) -> None:
            # Here the previous rollout's update is done: the policy a curve point should see.
            if self.num_timesteps - state["last_eval"] >= every and self.num_timesteps < steps:
                point()

        def _on_step(self) -> bool:
            report(self.num_timesteps, "train")
            # Stop exactly at the budget: on-policy methods would finish their rollout.
            return not stop and self.num_timesteps < steps

    try:
        remaining = steps - start
        if remaining > 0:
            model.learn(remaining, callback=CellCallback(), reset_num_timesteps=ckpt is None)
        stop.check()
        if state["last_eval"] < model.num_timesteps or not state["curve"]:
            point()
        report(int(model.num_timesteps), "eval")
        tests = final_tests(spec, sb3_chooser(model, recurrent), stop, method, MAX_BATCH)
    finally:
        venv.close()
    return {
        **tests,
        "curve": state["curve"],
        "steps": int(model.num_timesteps),
        "resumed_from": start or None,
        "train_s": clock["train_s"],
        "train_total_s": clock["train_s"],
    }


# -- teacher-only ---------------------------------------------------------------------------------


def run_teacher(cell_dir: Path, spec: dict[str, Any], report: Report, stop: Stop) -> dict[str, Any]:
    from telldrive.driving import action_index
    from telldrive.experiments.teachers import make_teacher
    from telldrive.teachers.predictive import PredictiveByConfig

    tc = TeacherConfig.model_validate(spec["teacher"])
    params = spec.get("params") or {}
    loop: dict[str, Any] | None = None
    if params.get("loop_rounds"):
        teacher, loop = closed_loop_teacher(cell_dir, spec, params, report, stop)
    elif tc.backend == "predictive":
        teacher = PredictiveByConfig()  # the model of each test config
    else:
        teacher = make_teacher(tc)

    def ask(env: Any, scene: Any, obs: Any) -> int:
        advice = teacher.advise([scene])[0]
        return action_index(env, advice.action if advice is not None else "cruise")

    choose = teacher.chooser() if isinstance(teacher, PredictiveByConfig) else ask

    try:
        report(0, "eval")
        # the offline experts decide from the state alone (the rule teacher's memory is only
        # read here); an LLM's cache and latency do not
        batch = MAX_BATCH if tc.offline else None
        tests = final_tests(spec, choose, stop, f"teacher-{tc.label}", batch)
        stats = teacher.stats() if hasattr(teacher, "stats") else None
    finally:
        if hasattr(teacher, "close"):
            teacher.close()
        memory = getattr(teacher, "memory", None)
        if memory is not None:  # the loop's memory, read by the test and left as it was
            memory.discard_hits()
            memory.close()
    out: dict[str, Any] = {**tests, "curve": [], "steps": 0, "teacher": tc.label}
    if stats is not None:
        out["teacher_stats"] = stats
    if loop is not None:
        out["loop"] = loop
    return out


def _drop(path: Path) -> None:
    """``path`` removed by a rename first, so that it is never seen half-deleted."""
    trash = path.with_name(f".{path.name}.old")
    shutil.rmtree(trash, ignore_errors=True)
    if path.exists():
        os.replace(path, trash)
    shutil.rmtree(trash, ignore_errors=True)


def closed_loop_teacher(
    cell_dir: Path, spec: dict[str, Any], params: dict[str, Any], report: Report, stop: Stop
) -> tuple[Any, dict[str, Any]]:
    """The rule teacher after ``loop_rounds`` rounds of its closed loop
    (``telldrive.teachers.loop.TeacherLoop`` in ``cell_dir/loop``, its log in
    ``loop/loop.log``), and what the loop did.

    Resumable by round: each round starts from a copy of the loop's folder (``loop.round``),
    so that a round interrupted half-way starts again from there."""
    from telldrive.memory.store import MemoryStore, StoreConfig
    from telldrive.teachers import RuleTeacher
    from telldrive.teachers.loop import LoopConfig, LoopState, TeacherLoop

    root, snap, copy = cell_dir / "loop", cell_dir / "loop.round", cell_dir / ".loop.round.tmp"
    config = LoopConfig(
        scenario=spec["scenario"],
        env_config=spec["env_config"],
        episodes=int(params["loop_episodes"]),
        validation_episodes=int(params["loop_validation_episodes"]),
    )
    shutil.rmtree(copy, ignore_errors=True)  # a copy never finished
    if snap.exists():  # a round was interrupted: its start stands
        _drop(root)
        os.replace(snap, root)
    db, state_path = root / "memory.sqlite3", root / "loop_state.json"
    if state_path.exists() and not db.exists():
        raise RuntimeError(
            f"{root}: the loop's state is there but not its memory ({db.name}); delete "
            f"{root} to run the loop again"
        )

    def state() -> LoopState:
        return LoopState.load(state_path) if state_path.exists() else LoopState()

    def log(text: str) -> None:
        with (root / "loop.log").open("a") as f:
            f.write(text + "\n")

    while (done := state().rounds_done) < int(params["loop_rounds"]):
        stop.check()
        report(done, "loop")
        root.mkdir(parents=True, exist_ok=True)  # round 0 starts from an empty folder
        shutil.copytree(root, copy)
        os.replace(copy, snap)
        loop = TeacherLoop(config, root)
        try:
            loop.run_round(log)
        finally:
            loop.close()
        _drop(snap)
    final = state()
    store = MemoryStore(StoreConfig(db_path=str(db), capacity=config.memory_capacity)).open()
    try:
        teacher = RuleTeacher(params=final.params, memory=store, lessons=final.kept_texts())
        kept = [x for x in final.lessons if x.status == "kept"]
        info = {
            "rounds": final.rounds_done,
            "params": final.params.model_dump(),
            "lessons_kept": len(kept),
            "lessons_rolled_back": len(final.lessons) - len(kept),
            "memory": store.table_counts(),
        }
    except BaseException:
        store.close()
        raise
    return teacher, info


RUNNERS: dict[str, Callable[[Path, dict[str, Any], Report, Stop], dict[str, Any]]] = {
    "la-ppo": run_ours,
    "a-ppo": run_ours,
    "v-ppo": run_ours,
    "dqn": run_sb3,
    "a2c": run_sb3,
    "recurrent-ppo": run_sb3,
    "teacher-only": run_teacher,
}


def iter_lines(path: Path) -> Iterator[dict[str, Any]]:
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                yield json.loads(line)
