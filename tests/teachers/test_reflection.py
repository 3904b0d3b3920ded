"""The Reflective Evaluator's pieces without a memory service (end to end: tests/services)."""

from __future__ import annotations

from telldrive.teachers.reflection import flagged_segment


def test_flagged_segment_ends_at_the_riskiest_step() -> None:
    seg = flagged_segment([0.1, 0.2, 5.0, 0.3], delta=1.0, window=2)
    assert seg is not None and (seg.first, seg.last) == (1, 2)
    assert flagged_segment([0.1, 0.2], delta=1.0, window=5) is None
