"""Compiled arithmetic for the lane geometry and the batched simulator (numba), bit-identical to
the numpy code it replaces.

What a kernel computes, and what it leaves to numpy:

- a kernel does only what rounds the same on every x86-64 CPU: ``+ - * /``, ``sqrt``, ``abs``,
  comparisons, min/max and the floor remainder (``%``, numpy's and Python's ``divmod`` rule),
  in the numpy code's evaluation order (numba contracts no multiply-add into an FMA);
- every transcendental function (sin, cos, tan, arcsin, arctan, arctan2, power with an array
  exponent) stays a numpy call between kernels, because numpy takes them from libm on one CPU
  and from SVML on another (AVX-512), for a 0-d operand as for an array, exactly as upstream's
  scalar calls do;
- dot products of 2-vectors: upstream's ``np.dot`` and this project's ``np.vecdot`` go through
  BLAS ``ddot``, whose scalar tail is ``a0*b0 + a1*b1`` on some CPUs and
  ``fma(a1, b1, a0*b0)`` on others. At first use the variant that equals ``np.vecdot`` on this CPU
  is chosen, over probe pairs that tell them apart; if neither equals it on every probe,
  ``enabled()`` is False and the numpy code runs.

``TELLDRIVE_KERNEL=0`` turns the kernels off (the numpy code runs; the results are the same).
Without numba installed they are off too.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

__all__ = ["DOT_VARIANT", "enabled", "reason"]

_REASON = ""
DOT_VARIANT: str | None = None  # "plain" / "fma"; None: the kernels are off
_K: Any = None


def _off(why: str) -> None:
    global _REASON
    _REASON = why


def reason() -> str:
    """Why the kernels are off ("" when they are on)."""
    enabled()
    return _REASON


def _build() -> Any:
    from telldrive.driving.fast import _compiled

    return _compiled


def _probe_pairs() -> tuple[np.ndarray, np.ndarray]:
    """2-vectors of the magnitudes the simulator multiplies (positions, directions, speeds),
    many of which round differently with and without a fused multiply-add."""
    rng = np.random.default_rng(20261223)
    n = 4096
    scale = 10.0 ** rng.uniform(-3, 3, size=(n, 1))
    a = rng.normal(size=(n, 2)) * scale
    b = rng.normal(size=(n, 2))
    return np.ascontiguousarray(a), np.ascontiguousarray(b)


def enabled() -> bool:
    """Whether the compiled kernels run (numba importable, a dot variant agrees with numpy's
    on this CPU, not turned off by ``TELLDRIVE_KERNEL=0``)."""
    global _K, DOT_VARIANT
    if _K is not None:
        return _K is not False
    if os.environ.get("TELLDRIVE_KERNEL", "1").strip().lower() in ("0", "false", "off", "no"):
        _off("TELLDRIVE_KERNEL=0")
        _K = False
        return False
    try:
        k = _build()
    except ImportError as exc:  # numba not installed
        _off(f"numba is not installed ({exc})")
        _K = False
        return False
    except Exception as exc:  # e.g. no writable cache directory (set NUMBA_CACHE_DIR)
        _off(f"the kernels did not compile: {type(exc).__name__}: {exc}")
        _K = False
        return False
    a, b = _probe_pairs()
    want = np.vecdot(a, b)
    for variant in ("plain", "fma"):
        got = np.empty(len(a))
        try:
            k.dots(a, b, variant == "fma", got)
        except Exception as exc:  # a kernel that does not compile here: the numpy code
            _off(f"the kernels did not compile: {type(exc).__name__}: {exc}")
            _K = False
            return False
        if np.array_equal(got.view(np.int64), want.view(np.int64)):
            DOT_VARIANT = variant
            k.use_fma = variant == "fma"  # what the callers pass to the kernels
            _K = k
            return True
    _off("no dot-product variant equals numpy's np.vecdot on this CPU")
    _K = False
    return False


def kernels() -> Any:
    """The compiled kernels (``enabled()`` must be True)."""
    if not enabled():
        raise RuntimeError(f"the compiled kernels are off: {_REASON}")
    return _K
