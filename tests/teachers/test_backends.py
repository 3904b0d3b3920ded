"""The OpenAI-compatible backend's pieces without HTTP (over HTTP: tests/services/teacher)."""

from __future__ import annotations

import email.utils
import time

from telldrive.teachers.backends import retry_after_s


def test_retry_after_reads_seconds_and_http_dates() -> None:
    assert retry_after_s("2") == 2.0
    assert retry_after_s(None) is None and retry_after_s("soon") is None
    date = email.utils.formatdate(time.time() + 30, usegmt=True)
    assert 25 < (retry_after_s(date) or 0) <= 31
