"""The speed layer against the torch policy: engines, decisions, the reply template."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from services.student.engine import TorchEngine
from services.student.fast.engine import NumpyEngine
from services.student.fast.replies import ReplyTemplate
from services.student.replies import ModelReplies
from services.student.serving import BadObservation, Decision, ModelSet
from services.student.settings import Settings
from telldrive import registry
from telldrive.rl import load_checkpoint
from telldrive.rl.networks import StudentPolicy

from .helpers import make_checkpoint

ALGOS = ("v-ppo", "a-ppo", "la-ppo")
SHAPE = (18, 7)  # the default layout: 10 Kinematics rows, 8 ego-state rows


def observations(n: int, seed: int = 0) -> np.ndarray:
    """Observations like the env's: in [-1, 1], some vehicles absent (rows of zeros)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, size=(n, *SHAPE)).astype(np.float32)
    for k in range(n):
        x[k, 1 + k % 9 : 10] = 0.0
    return x


def torch_policy(policy: StudentPolicy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """StudentPolicy's own probabilities and values, in float64."""
    with torch.inference_mode():
        out = policy.eval()(torch.from_numpy(x))
    probs = torch.softmax(out.logits.double(), dim=-1).numpy()
    return probs, out.value.double().numpy()


@pytest.mark.parametrize("algo", ALGOS)
def test_decide_one_gives_the_probabilities_of_the_torch_policy(tmp_path: Path, algo: str) -> None:
    reg = tmp_path / "registry"
    for seed in (1, 2):  # two versions: the second one checks the template of a reload
        ckpt = make_checkpoint(tmp_path / f"ckpt{seed}", algo=algo, seed=seed)
        registry.publish(ckpt, reg, "intersection")
    for engine in ("numpy", "torch"):
        models = ModelSet(Settings(registry=str(reg), scenarios=["intersection"], engine=engine))
        models.sync()
        model = models.get("intersection")
        policy = load_checkpoint(registry.version_dir(reg, "intersection", model.version))[0]
        x = observations(16)
        probs, values = torch_policy(policy, x)
        for k in range(len(x)):
            d = models.decide_one(model, x[k].tolist(), True)
            assert np.allclose(d.probabilities, probs[k], rtol=0, atol=1e-6), (engine, k)
            assert abs(d.value - values[k]) < 1e-5, (engine, k)
            assert d.action == int(np.argmax(probs[k]))
            assert type(d.value) is float and all(type(p) is float for p in d.probabilities)


@pytest.mark.parametrize(("algo", "heads", "hidden"), [("la-ppo", 1, 32), ("la-ppo", 3, 48)])
def test_numpy_engine_is_exact_for_other_widths_and_head_counts(
    algo: str, heads: int, hidden: int
) -> None:
    torch.manual_seed(0)
    policy = StudentPolicy(SHAPE[0] * SHAPE[1], 5, algo, hidden, heads)  # type: ignore[arg-type]
    for p in policy.parameters():  # trained-like weights, biases included
        p.data.normal_(0.0, 0.3)
    engine = NumpyEngine(policy, SHAPE)
    x = observations(8, seed=1)
    with torch.inference_mode():
        out = policy.eval()(torch.from_numpy(x))
    for k in range(len(x)):
        engine.input[0] = x[k]
        got = engine.values()
        assert np.allclose(got[:5], out.logits[k].numpy(), atol=2e-5), k
        assert abs(got[5] - float(out.value[k])) < 2e-5, k


@pytest.mark.parametrize("algo", ALGOS)
def test_numpy_engine_serves_the_value_of_a_separate_critic(algo: str) -> None:
    """``critic: separate`` (V(s) from its own MLP): the served value is that critic's, one by
    one and batched, and an infinite entry still makes every output NaN."""
    torch.manual_seed(0)
    policy = StudentPolicy(SHAPE[0] * SHAPE[1], 5, algo, 32, 2, critic="separate")  # type: ignore[arg-type]
    for p in policy.parameters():
        p.data.normal_(0.0, 0.3)
    engine = NumpyEngine(policy, SHAPE)
    x = observations(8, seed=2)
    with torch.inference_mode():
        out = policy.eval()(torch.from_numpy(x))
    shared_head = policy.v(policy.f_s(torch.from_numpy(x).reshape(8, -1))).squeeze(-1)
    assert not torch.allclose(out.value, shared_head, atol=1e-2)  # the test can tell them apart
    for k in range(len(x)):
        engine.input[0] = x[k]
        got = engine.values()
        assert np.allclose(got[:5], out.logits[k].numpy(), atol=2e-5), k
        assert abs(got[5] - float(out.value[k])) < 2e-5, k
        assert abs(float(engine.one().value[0]) - float(out.value[k])) < 2e-5, k
    batch = engine.batch(x)
    assert np.allclose(batch.logits, out.logits.numpy(), atol=2e-5)
    assert np.allclose(batch.value, out.value.numpy(), atol=2e-5)
    engine.input[0] = x[0]
    engine.input[0][3, 2] = np.inf
    with np.errstate(all="ignore"):
        assert all(np.isnan(engine.values()))


@pytest.mark.parametrize("algo", ALGOS)
def test_an_infinite_entry_makes_every_output_nan(tmp_path: Path, algo: str) -> None:
    policy = load_checkpoint(make_checkpoint(tmp_path / algo, algo=algo, seed=4))[0]
    for engine in (NumpyEngine(policy, SHAPE), TorchEngine(policy, SHAPE)):
        for where in [(0, 0), (3, 2), (9, 6), (17, 6)]:
            for bad in (np.inf, -np.inf):
                engine.input[0] = observations(1)[0]
                engine.input[0][where] = bad
                with np.errstate(all="ignore"):
                    assert all(np.isnan(engine.values())), (engine.name, where, bad)
            engine.input[0] = observations(1)[0]
            assert all(np.isfinite(engine.values()))  # and nothing stays behind
    assert NumpyEngine(policy, SHAPE).checks_input is False  # this BLAS spreads the NaN


def test_a_number_past_float32_is_refused_with_its_index(tmp_path: Path) -> None:
    reg = tmp_path / "registry"
    registry.publish(make_checkpoint(tmp_path / "c", algo="la-ppo"), reg, "intersection")
    models = ModelSet(Settings(registry=str(reg), scenarios=["intersection"]))
    models.sync()
    model = models.get("intersection")
    obs = observations(1)[0].tolist()
    obs[4][5] = 1e39
    with pytest.raises(BadObservation, match=r"infinity .* at index \[0, 4, 5\]") as info:
        models.decide_one(model, obs, True)
    assert info.value.cause == "non_finite"
    obs[4][5] = 3e38  # finite in float32: answered
    assert np.isfinite(models.decide_one(model, obs, True).value)


def test_the_reply_template_writes_what_json_dumps_and_the_reference_write() -> None:
    names = ("IDLE", 'say "hi"', "100% left", "ünïcode", "back\\slash")
    template, reference = ReplyTemplate("merge", 12, names), ModelReplies("merge", 12, names)
    probs = [0.1, 1e-300, 0.30000000000000004, 2.5e-08, 0.6]
    for action, deterministic, value in [(0, True, -0.0), (3, False, 12345.678), (1, True, 1e20)]:
        d = Decision(action, probs, value)
        expected = {
            "action": action,
            "action_name": names[action],
            "probabilities": dict(zip(names, probs, strict=True)),
            "value": value,
            "scenario": "merge",
            "model_version": 12,
            "deterministic": deterministic,
            "server_time_ms": 0.0421,
        }
        reply = template.decide(d, deterministic, 0.0421)
        assert reply == json.dumps(expected).encode()
        assert json.loads(reply) == expected
        assert json.loads(reference.decide(d, deterministic, 0.0421)) == expected
