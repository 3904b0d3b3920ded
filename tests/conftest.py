"""Speed tiers. ``slow`` marks the tests that start real processes (the system tests, the OpenAPI
fuzzing), train for real, or simulate for more than a few seconds; ``make test-fast`` skips them,
``make test`` (the CI command) runs everything."""

from pathlib import Path

import pytest

#: Folders of tests/ whose every test is slow: real redis-server, uvicorn and browser processes.
SLOW_FOLDERS = ("system", "fuzz")
TESTS = Path(__file__).parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        parts = Path(str(item.path)).resolve().relative_to(TESTS.resolve()).parts
        if parts and parts[0] in SLOW_FOLDERS:
            item.add_marker(pytest.mark.slow)
