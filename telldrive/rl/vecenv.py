"""A light vector env for the trainer: gymnasium's AsyncVectorEnv semantics with less overhead.

It behaves like ``gym.vector.AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)``:

- ``reset(seed=[s_0, ...])`` resets env i with ``seed=s_i`` (an int seeds env i with
  ``seed + i``, None leaves them unseeded);
- ``step(actions)``: an env whose episode ends (terminated or truncated) is reset, unseeded, in
  the same step; the returned observation is the reset one, and ``info["final_obs"][i]`` /
  ``info["final_info"]`` hold the ended episode's last observation and info;
- infos are stacked exactly like gymnasium's (an array per key with a ``_key`` mask, dicts
  recursively), rewards are float64, terminations and truncations bool.

What it leaves out: shared memory (observations are small and travel pickled with the rest of
the step, one message each way per env), space checks, the async state machine, rendering.
The first ``local`` envs live in the main process and are stepped there while the workers step
theirs, so one env per vector env costs no process, pipe or pickling at all. Each worker holds
``group`` envs (default 1). With ``batched=True`` (envs with ``simulation: "batched"``), the
local envs and each worker's envs are simulated as one batch (``telldrive.driving.batched``),
which gives each env exactly the trajectory it has alone.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from telldrive.driving.vector import PerEnvVectorEnv, stack_steps, step_group

__all__ = ["VecEnvError", "VectorEnv"]


class VecEnvError(RuntimeError):
    """An env raised in a worker; the message carries the worker's traceback."""


def _call(env: gym.Env, name: str, args: Sequence[Any], kwargs: dict[str, Any]) -> Any:
    attr = env.get_wrapper_attr(name)
    return attr(*args, **kwargs) if callable(attr) else attr


def _worker(
    index: int,
    fns: list[Callable[[], gym.Env]],
    batched: bool,
    conn: Connection,
    parent: Connection,
) -> None:
    # Ctrl-C and SIGTERM are the main process's to handle: it stops and then closes us. A worker
    # whose main process died reads EOF and ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    parent.close()
    envs: list[gym.Env] = []
    try:
        envs = [fn() for fn in fns]
        conn.send((True, None))
        while True:
            cmd, data = conn.recv()
            if cmd == "step":
                conn.send((True, step_group(envs, data, batched)))
            elif cmd == "reset":
                conn.send((True, [env.reset(**d) for env, d in zip(envs, data, strict=True)]))
            elif cmd == "call":
                conn.send((True, [_call(env, *d) for env, d in zip(envs, data, strict=True)]))
            elif cmd == "close":
                conn.send((True, None))
                break
            else:
                raise ValueError(f"unknown command {cmd!r}")
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass  # the main process went away
    except Exception as exc:
        with contextlib.suppress(BrokenPipeError, OSError):
            where = f"env {index}" if len(fns) == 1 else f"envs {index}-{index + len(fns) - 1}"
            conn.send((False, f"{where}: {exc!r}\n{traceback.format_exc()}"))
    finally:
        for env in envs:
            env.close()
        conn.close()


class VectorEnv(PerEnvVectorEnv):
    """``num_envs`` copies of an env: the first ``local`` in this process, the rest in workers."""

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        local: int = 1,
        context: str = "fork",
        group: int = 1,
        batched: bool = False,
    ) -> None:
        if not env_fns:
            raise ValueError("VectorEnv needs at least one env")
        if group < 1:
            raise ValueError(f"group: envs per worker must be at least 1, got {group}")
        self.num_envs = len(env_fns)
        self.local = max(0, min(local, self.num_envs))
        self.batched = batched
        self._envs: list[gym.Env] = []
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        #: envs per worker, in env order after the local ones
        self._sizes: list[int] = []
        ctx: Any = mp.get_context(context)
        try:
            for i in range(self.local, self.num_envs, group):
                fns = list(env_fns[i : i + group])
                self._sizes.append(len(fns))
                parent, child = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker,
                    args=(i, fns, batched, child, parent),
                    name=f"telldrive-env-{i}",
                )
                proc.daemon = True
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            # After the forks, so that no worker carries a copy of the local envs.
            self._envs = [fn() for fn in env_fns[: self.local]]
            self._recv_all()  # each worker has built its env
            if self._envs:
                self.single_observation_space = self._envs[0].observation_space
                self.single_action_space = self._envs[0].action_space
            else:
                self.single_observation_space, self.single_action_space = self._remote_spaces()
        except BaseException:
            self.close()
            raise
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        self.closed = False

    def _remote_spaces(self) -> tuple[gym.Space, gym.Space]:
        n = self._sizes[0]
        self._conns[0].send(("call", [("observation_space", (), {})] * n))
        obs_space = self._recv(0)[0]
        self._conns[0].send(("call", [("action_space", (), {})] * n))
        return obs_space, self._recv(0)[0]

    def _recv(self, k: int) -> Any:
        """The answer of worker k; a worker's error is raised here."""
        try:
            ok, payload = self._conns[k].recv()
        except EOFError:
            first = self.local + sum(self._sizes[:k])
            raise VecEnvError(f"env {first}: the worker process died") from None
        if not ok:
            raise VecEnvError(payload)
        return payload

    def _recv_all(self) -> list[Any]:
        out, error = [], None
        for k in range(len(self._conns)):
            try:
                out.append(self._recv(k))
            except VecEnvError as exc:  # read every pipe, so none is left out of step
                error = error or exc
        if error is not None:
            raise error
        return out

    def _broadcast(
        self,
        cmd: str,
        data: Sequence[Any],
        local: Callable[[gym.Env, Any], Any] | None = None,
    ) -> list[Any]:
        """``cmd`` on every env, one item of ``data`` each (here: ``local(env, item)``; a step:
        the group's step)."""
        start = self.local
        for conn, size in zip(self._conns, self._sizes, strict=True):
            conn.send((cmd, list(data[start : start + size])))
            start += size
        mine = list(data[: self.local])
        if cmd == "step":
            here = step_group(self._envs, mine, self.batched) if self._envs else []
        else:
            assert local is not None
            here = [local(env, d) for env, d in zip(self._envs, mine, strict=True)]
        return here + [r for group in self._recv_all() for r in group]

    def _reset_each(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        return self._broadcast("reset", kwargs, lambda env, kw: env.reset(**kw))

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        return stack_steps(self, self._broadcast("step", list(actions)))

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        data = [(name, args, kwargs)] * self.num_envs
        return tuple(self._broadcast("call", data, lambda env, d: _call(env, *d)))

    def close(self, **kwargs: Any) -> None:
        if getattr(self, "closed", False):
            return
        self.closed = True
        for conn in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(("close", None))
        for conn in self._conns:
            try:
                if conn.poll(5):
                    conn.recv()
            except (EOFError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=1)
        for env in self._envs:
            env.close()
        self._envs, self._conns, self._procs = [], [], []
