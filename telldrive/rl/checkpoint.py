"""Checkpoints in a safe format: safetensors weights plus a JSON sidecar; nothing is unpickled."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from telldrive.rl.config import TrainConfig
from telldrive.rl.networks import StudentPolicy

FORMAT = "telldrive-checkpoint/1"
#: The files of a checkpoint directory.
CHECKPOINT_FILES = ("model.safetensors", "meta.json")
#: Mode of checkpoint files: readable by a student running as another user (a container), as
#: the files a user writes by hand are (safetensors itself creates them 0600).
FILE_MODE = 0o644


class CheckpointError(ValueError):
    pass


@dataclass(frozen=True)
class ObservationSpec:
    shape: tuple[int, ...]
    action_names: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "action_names": list(self.action_names)}


def checkpoint_dir(path: Path | str) -> Path:
    """The checkpoint directory a user means: the directory itself, or one of its files
    (``RUN/checkpoints/best/model.safetensors`` is the file one would naturally pass)."""
    p = Path(path)
    return p.parent if p.name in CHECKPOINT_FILES and not p.is_dir() else p


def run_dir(path: Path | str) -> Path:
    """The run directory a user means: the run itself, or one of its checkpoints (a directory
    ``RUN/checkpoints/NAME`` or a file in it)."""
    p = checkpoint_dir(path)
    if p.parent.name == "checkpoints" and (p / "meta.json").is_file():
        return p.parent.parent
    return p


def holds_run(path: Path | str) -> bool:
    """True if ``path`` holds a training run (its log or its checkpoints), which a new run must
    never write into: it would replace the run's checkpoints and mix two runs in one log."""
    p = Path(path)
    return (p / "log.jsonl").exists() or (p / "checkpoints").exists()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.chmod(tmp, FILE_MODE)
    os.replace(tmp, path)


def save_checkpoint(
    directory: Path,
    policy: StudentPolicy,
    config: TrainConfig,
    spec: ObservationSpec,
    state: dict[str, Any],
    tensors: dict[str, torch.Tensor] | None = None,
    evaluated: dict[str, Any] | None = None,
) -> Path:
    """Write model.safetensors + meta.json into ``directory`` (each file replaced atomically).

    ``evaluated``: the evaluation of this very policy (``step``, ``success_rate``,
    ``mean_return``, ...), recorded as ``meta["eval"]``; ``telldrive publish`` takes the
    version's score from it."""
    directory.mkdir(parents=True, exist_ok=True)
    weights = {f"policy.{k}": v.detach().contiguous() for k, v in policy.state_dict().items()}
    weights.update({k: v.contiguous() for k, v in (tensors or {}).items()})
    tmp = directory / "model.safetensors.tmp"
    save_file(weights, str(tmp))
    os.chmod(tmp, FILE_MODE)
    os.replace(tmp, directory / "model.safetensors")
    meta = {
        "format": FORMAT,
        "config": config.model_dump(mode="json"),
        "observation": spec.as_dict(),
        "state": state,
    }
    if evaluated is not None:
        meta["eval"] = evaluated
    _atomic_write(directory / "meta.json", json.dumps(meta, indent=2).encode())
    return directory


def read_meta(directory: Path | str) -> dict[str, Any]:
    """The sidecar of the checkpoint at ``directory`` (or at one of its files)."""
    directory = checkpoint_dir(directory)
    meta_path = directory / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {str(directory)!r} (meta.json missing)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"unreadable checkpoint {str(meta_path)!r}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{str(meta_path)!r} is not a {FORMAT} checkpoint")
    _settle_ego_state(meta)
    return meta


def _settle_ego_state(meta: dict[str, Any]) -> None:
    """Write the env option ``ego_state`` into a config that leaves it to a default it did not have.

    The default changed (Kinematics rows alone before, ``EGO_STATE_DEFAULT`` now); the saved
    observation shape says which layout the policy was trained on: the scenario's Kinematics
    rows, or those plus the ego-state rows. A config that had the default stays as saved; any
    other shape is left to the shape checks.
    """
    from telldrive.driving.observation import EGO_ROWS, EGO_STATE_DEFAULT, observation_shape

    cfg, obs = meta.get("config"), meta.get("observation")
    if not isinstance(cfg, dict) or not isinstance(obs, dict):
        return
    env, shape = cfg.get("env_config", {}), obs.get("shape")
    if not isinstance(env, dict) or "ego_state" in env or not isinstance(shape, list) or not shape:
        return
    try:
        observed = env.get("observation", {}).get("vehicles_count")
        rows = (
            int(observed) if observed is not None else observation_shape(cfg["scenario"], False)[0]
        )
    except (KeyError, TypeError, ValueError, AttributeError):
        return
    ego_state = {rows: False, rows + len(EGO_ROWS): True}.get(shape[0])
    if ego_state is not None and ego_state != EGO_STATE_DEFAULT:
        cfg["env_config"] = {**env, "ego_state": ego_state}


def load_checkpoint(
    directory: Path | str,
    scenario: str | None = None,
    obs_shape: tuple[int, ...] | None = None,
) -> tuple[StudentPolicy, TrainConfig, ObservationSpec, dict[str, Any], dict[str, torch.Tensor]]:
    """Rebuild the policy; refuse a checkpoint for another scenario or observation shape."""
    directory = checkpoint_dir(directory)
    meta = read_meta(directory)
    try:
        config = TrainConfig.model_validate(meta["config"])
        spec = ObservationSpec(
            tuple(meta["observation"]["shape"]), tuple(meta["observation"]["action_names"])
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(directory)!r} has a bad meta.json: {exc}") from None
    if scenario is not None and config.scenario != scenario:
        raise CheckpointError(
            f"checkpoint {str(directory)!r} is for scenario {config.scenario!r}, not {scenario!r}"
        )
    if obs_shape is not None and tuple(obs_shape) != spec.shape:
        raise CheckpointError(
            f"checkpoint {str(directory)!r} expects observations of shape {spec.shape}, "
            f"the env gives {tuple(obs_shape)}"
        )
    try:
        weights = load_file(str(directory / "model.safetensors"))
    except Exception as exc:  # safetensors raises its own error types
        raise CheckpointError(f"unreadable weights in {str(directory)!r}: {exc}") from None
    obs_dim = 1
    for d in spec.shape:
        obs_dim *= d
    policy = StudentPolicy(
        obs_dim, len(spec.action_names), config.algo, config.hidden, config.heads, config.critic
    )
    sd = {k[len("policy.") :]: v for k, v in weights.items() if k.startswith("policy.")}
    try:
        policy.load_state_dict(sd)
    except RuntimeError as exc:
        raise CheckpointError(
            f"checkpoint {str(directory)!r} does not fit its network: {exc}"
        ) from None
    extra = {k: v for k, v in weights.items() if not k.startswith("policy.")}
    return policy, config, spec, meta.get("state", {}), extra
