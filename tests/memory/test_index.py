from __future__ import annotations

import numpy as np
import pytest

from telldrive.memory.index import ScenarioIndex, normalize


def test_search_matches_brute_force_cosine() -> None:
    rng = np.random.default_rng(1)
    z = rng.normal(size=(500, 29)).astype(np.float32)
    ix = ScenarioIndex(29)
    for i, v in enumerate(z):
        ix.add(i + 1, normalize(v), "cruise")
    q = rng.normal(size=29).astype(np.float32)
    cos = z @ q / (np.linalg.norm(z, axis=1) * np.linalg.norm(q))
    hits = ix.search(normalize(q), 3)
    assert [i for i, _ in hits] == [int(j) + 1 for j in np.argsort(-cos)[:3]]
    assert [s for _, s in hits] == pytest.approx(sorted(cos, reverse=True)[:3], abs=1e-5)


def test_remove_keeps_the_other_rows_findable() -> None:
    ix = ScenarioIndex(3)
    for i, v in enumerate(np.eye(3, dtype=np.float32)):
        ix.add(i + 1, v, "cruise")
    ix.remove(1)
    assert len(ix) == 2 and 1 not in ix
    assert ix.search(np.array([0, 0, 1], np.float32), 1) == [(3, 1.0)]
    assert ix.search(np.array([1, 0, 0], np.float32), 5, min_similarity=0.5) == []


def test_best_match_only_considers_the_same_action() -> None:
    ix = ScenarioIndex(2)
    ix.add(1, np.array([1, 0], np.float32), "cruise")
    ix.add(2, normalize(np.array([1, 0.1], np.float32)), "slow_down")
    match = ix.best_match(np.array([1, 0], np.float32), "slow_down")
    assert match is not None and match[0] == 2
    assert ix.best_match(np.array([1, 0], np.float32), "turn_left") is None


def test_zero_and_non_finite_vectors_are_refused() -> None:
    with pytest.raises(ValueError, match="zero norm"):
        normalize(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="finite"):
        normalize(np.array([1e39, 0.0]))  # overflows float32
