"""Batched evaluation (``run_episodes_batched``, and ``run_episodes`` with ``batch``) gives
``run_episodes``' episodes one by one."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from telldrive import evaluation
from telldrive.driving.batched import BatchedUnsupported
from telldrive.evaluation import (
    STATE_ONLY,
    EpisodeTrace,
    make_chooser,
    run_episodes,
    run_episodes_batched,
)
from telldrive.schemas import SCENARIOS


@pytest.mark.parametrize("policy", STATE_ONLY)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_batched_episodes_are_the_episodes_run_one_by_one(scenario: str, policy: str) -> None:
    chooser, config = make_chooser(policy, 0)
    short = {**config, **({"duration": 6} if scenario != "merge" else {})}
    alone = list(run_episodes(scenario, chooser, 4, 700, short))
    together = run_episodes_batched(scenario, chooser, range(700, 704), short)
    assert len(together) == 4
    for a, b in zip(alone, together, strict=True):
        assert (a.success, a.crashed, a.timed_out, a.steps) == (
            b.success,
            b.crashed,
            b.timed_out,
            b.steps,
        )
        assert a.episode_return == pytest.approx(b.episode_return, abs=1e-9)
        assert a.mean_speed == pytest.approx(b.mean_speed, abs=1e-9)
        assert a.mean_delta_ttcp == pytest.approx(b.mean_delta_ttcp, abs=1e-9)
    # not one episode four times (idm on merge never merges: only the traffic differs)
    assert len({(r.steps, r.episode_return, r.mean_delta_ttcp) for r in together}) > 1


def _traces(run: Any, *args: Any) -> list[tuple[Any, ...]]:
    traces: list[EpisodeTrace] = []
    run(*args, on_episode=traces.append)
    return [
        (
            t.seed,
            t.actions,
            t.rewards,
            t.infractions,
            t.crashed,
            t.success,
            [s.model_dump_json() for s in t.scenes],
            [np.asarray(o).tobytes() for o in t.observations],
        )
        for t in traces
    ]


def test_batched_evaluation_hands_on_the_same_traces_in_episode_order() -> None:
    """What reflection reads (scenes, actions, rewards, observations), batch after batch."""
    rule, _ = make_chooser("rule", 0)
    short = {"duration": 6}
    alone = _traces(
        lambda *a, on_episode: list(run_episodes(*a, on_episode=on_episode)),
        "intersection",
        rule,
        5,
        40,
        short,
    )
    batched = _traces(
        lambda *a, on_episode: run_episodes_batched(*a, on_episode=on_episode, batch=2),
        "intersection",
        rule,
        range(40, 45),
        short,
    )
    # run_episodes(batch=...) goes through the batched simulator, batch after batch
    batches: list[int] = []
    real = evaluation._batch_of_episodes

    def counted(*a: Any) -> Any:
        batches.append(len(a[2]))
        return real(*a)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(evaluation, "_batch_of_episodes", counted)
        through_run = _traces(
            lambda *a, on_episode: list(run_episodes(*a, on_episode=on_episode, batch=2)),
            "intersection",
            rule,
            5,
            40,
            short,
        )
    assert [t[0] for t in alone] == [40, 41, 42, 43, 44]
    assert batched == alone and through_run == alone and batches == [2, 2, 1]


def test_a_config_the_batched_simulator_refuses_is_evaluated_one_by_one() -> None:
    rule, _ = make_chooser("rule", 0)
    config = {"duration": 4, "show_trajectories": True}  # batched does not record histories
    with pytest.raises(BatchedUnsupported, match="show_trajectories"):
        run_episodes_batched("merge", rule, [5, 6], config)
    got = list(run_episodes("merge", rule, 2, 5, config, batch=64))
    want = list(run_episodes("merge", rule, 2, 5, config))
    assert [(r.steps, r.episode_return) for r in got] == [(r.steps, r.episode_return) for r in want]
    with pytest.raises(ValueError, match="batch must be at least 1, got 0"):
        list(run_episodes("merge", rule, 2, 5, {"duration": 4}, batch=0))


def test_a_sampling_student_chooser_draws_from_its_generator_reproducibly() -> None:
    import torch

    from telldrive.evaluation import policy_chooser

    class Policy(torch.nn.Module):
        """Logits favouring action 2 (p = 0.4) over four others (0.15 each)."""

        def forward(self, obs: torch.Tensor) -> Any:
            logits = torch.log(torch.tensor([[0.15, 0.15, 0.4, 0.15, 0.15]]))
            return type("Out", (), {"logits": logits.expand(obs.shape[0], -1)})()

    obs = np.zeros((3, 4), dtype=np.float32)

    def draws(seed: int) -> list[int]:
        gen = torch.Generator().manual_seed(seed)
        choose = policy_chooser(Policy(), deterministic=False, generator=gen)
        return [choose(None, None, obs) for _ in range(200)]

    first = draws(7)
    assert first == draws(7)  # the same generator seed: the same actions
    assert first != draws(8)
    assert set(first) == {0, 1, 2, 3, 4}  # every action is drawn, not only the greedy one
    assert 0.3 < first.count(2) / 200 < 0.5
    assert policy_chooser(Policy())(None, None, obs) == 2  # greedy
