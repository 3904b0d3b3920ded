"""The in-RAM cosine index: per scenario, a normalized float32 matrix and the row ids.

Cosine similarity of unit vectors is a dot product, so a top-k search is one mat-vec and one
``argpartition``. The matrix is stored transposed, (dim, n), and multiplied with ``einsum``
rather than BLAS: on a busy machine OpenBLAS's threaded sgemv took 8-12 ms for 1e5 x 29, the
einsum 0.3 ms (measured; bench/memory_search.py has the end-to-end numbers). SQLite stays the
source of truth; the store rebuilds this index from it at start and applies every committed
write to it.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

from telldrive.schemas import ACTIONS

ACTION_CODES: dict[str, int] = {name: i for i, name in enumerate(ACTIONS)}


def normalize(z: np.ndarray) -> np.ndarray:
    """z / ||z|| as float32; ValueError for a zero or non-finite vector."""
    with np.errstate(over="ignore"):  # 1e39 becomes inf in float32: refused just below
        z = np.asarray(z, dtype=np.float32)
    if not np.all(np.isfinite(z)):
        raise ValueError("z has a value that is not finite as float32")
    norm = float(np.linalg.norm(z.astype(np.float64)))
    if norm == 0.0 or not np.isfinite(norm):
        raise ValueError("z has zero norm: cosine similarity is undefined")
    return (z / np.float32(norm)).astype(np.float32)


class ScenarioIndex:
    """Unit vectors of one scenario, in a growable buffer; delete swaps in the last row."""

    def __init__(self, dim: int, capacity: int = 64) -> None:
        self.dim = dim
        self._mat = np.zeros((dim, capacity), dtype=np.float32)  # column r: unit vector of row r
        self._ids = np.zeros(capacity, dtype=np.int64)
        self._actions = np.zeros(capacity, dtype=np.int8)
        self._n = 0
        self._row: dict[int, int] = {}

    @classmethod
    def from_arrays(
        cls, ids: np.ndarray, units: np.ndarray, actions: Sequence[str]
    ) -> ScenarioIndex:
        """Bulk load (the rebuild at start): rows of ``units`` must be unit vectors."""
        n, dim = units.shape
        ix = cls(dim, capacity=max(64, n))
        ix._mat[:, :n] = units.T
        ix._ids[:n] = ids
        ix._actions[:n] = [ACTION_CODES[a] for a in actions]
        ix._row = {int(i): r for r, i in enumerate(ids)}
        ix._n = n
        return ix

    def __len__(self) -> int:
        return self._n

    def __contains__(self, record_id: object) -> bool:
        return record_id in self._row

    def ids(self) -> set[int]:
        return set(self._row)

    def _grow(self) -> None:
        cap = max(64, 2 * len(self._ids))
        mat = np.zeros((self.dim, cap), dtype=np.float32)
        mat[:, : self._n] = self._mat[:, : self._n]
        self._mat = mat
        for name in ("_ids", "_actions"):
            old = getattr(self, name)
            new = np.zeros(cap, dtype=old.dtype)
            new[: self._n] = old[: self._n]
            setattr(self, name, new)

    def _sims(self, unit: np.ndarray) -> np.ndarray:
        # einsum, not `@`: see the module docstring (BLAS threads on a shared machine).
        return np.einsum("j,ji->i", unit.astype(np.float32, copy=False), self._mat[:, : self._n])

    def add(self, record_id: int, unit: np.ndarray, action: str) -> None:
        if record_id in self._row:
            self.replace(record_id, unit, action)
            return
        if self._n == len(self._ids):
            self._grow()
        r = self._n
        self._mat[:, r] = unit
        self._ids[r] = record_id
        self._actions[r] = ACTION_CODES[action]
        self._row[record_id] = r
        self._n += 1

    def replace(self, record_id: int, unit: np.ndarray, action: str) -> None:
        r = self._row[record_id]
        self._mat[:, r] = unit
        self._actions[r] = ACTION_CODES[action]

    def remove(self, record_id: int) -> None:
        r = self._row.pop(record_id, None)
        if r is None:
            return
        last = self._n - 1
        if r != last:
            moved = int(self._ids[last])
            self._mat[:, r] = self._mat[:, last]
            self._ids[r] = moved
            self._actions[r] = self._actions[last]
            self._row[moved] = r
        self._n = last

    def search(
        self, unit: np.ndarray, k: int, min_similarity: float | None = None
    ) -> list[tuple[int, float]]:
        """The k most similar (id, similarity), most similar first."""
        n = self._n
        if n == 0:
            return []
        sims = self._sims(unit)
        if k < n:
            top = np.argpartition(sims, n - k)[n - k :]
            top = top[np.argsort(-sims[top], kind="stable")]
        else:
            top = np.argsort(-sims, kind="stable")
        out = [(int(self._ids[i]), float(np.clip(sims[i], -1.0, 1.0))) for i in top]
        if min_similarity is not None:
            out = [(i, s) for i, s in out if s >= min_similarity]
        return out

    def best_match(
        self, unit: np.ndarray, action: str, exclude: Collection[int] = ()
    ) -> tuple[int, float] | None:
        """The most similar record with the same action (near-duplicate candidate)."""
        n = self._n
        if n == 0:
            return None
        sims = self._sims(unit)
        sims[self._actions[:n] != ACTION_CODES[action]] = -np.inf
        for rid in exclude:
            r = self._row.get(rid)
            if r is not None:
                sims[r] = -np.inf
        best = int(np.argmax(sims))
        if not np.isfinite(sims[best]):
            return None
        return int(self._ids[best]), float(sims[best])


class VectorIndex:
    """One ScenarioIndex per scenario, all with their configured dimension."""

    def __init__(self, dims: dict[str, int]) -> None:
        self.dims = dict(dims)
        self.scenarios = {s: ScenarioIndex(d) for s, d in self.dims.items()}

    def __getitem__(self, scenario: str) -> ScenarioIndex:
        return self.scenarios[scenario]

    def counts(self) -> dict[str, int]:
        return {s: len(ix) for s, ix in self.scenarios.items()}

    def clear(self) -> None:
        self.scenarios = {s: ScenarioIndex(d) for s, d in self.dims.items()}
