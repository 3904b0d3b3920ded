"""schemathesis against every service's own OpenAPI document, over real HTTP: no 5xx, ever.

Every operation, state-changing ones included (with the bearer token), gets schemathesis'
examples, coverage and fuzzing phases, valid and invalid requests. The only 5xx allowed are the
documented 503s: GET /readyz (not ready yet), and /decide or /decide/batch for a scenario with
no model published (the student here has one for every scenario).

Knobs (environment):
- TELLDRIVE_FUZZ_EXAMPLES: cases per operation in the fuzzing phase (default 25);
- TELLDRIVE_FUZZ_SEED: 0 (the default) derandomizes, so that CI runs the same cases every time;
  any other seed is a random run that the same seed reproduces;
- TELLDRIVE_FUZZ_COVERAGE: ``positive`` (default: the coverage phase's boundary values of
  valid requests) or ``all`` (also its invalid ones: a type mismatch per field, ...: many more).
``make fuzz`` runs many more cases, all of them, from a new seed.
"""

from __future__ import annotations

import os
from typing import Any

import pytest
import schemathesis
from schemathesis.checks import not_a_server_error

from tests.fuzz.conftest import TOKEN, Service

EXAMPLES = int(os.environ.get("TELLDRIVE_FUZZ_EXAMPLES", "25"))
SEED = int(os.environ.get("TELLDRIVE_FUZZ_SEED", "0"))
COVERAGE = os.environ.get("TELLDRIVE_FUZZ_COVERAGE", "positive")
AUTH = {"Authorization": f"Bearer {TOKEN}"}

#: The documented 503s, and a text their body has: readiness, and a scenario with no model yet.
DOCUMENTED_503 = {
    ("GET", "/readyz"): "",
    ("POST", "/decide"): "no model for scenario",
    ("POST", "/decide/batch"): "no model for scenario",
}

pytestmark = pytest.mark.slow


def config() -> schemathesis.Config:
    if COVERAGE not in ("positive", "all"):
        raise ValueError(f"TELLDRIVE_FUZZ_COVERAGE must be positive or all, not {COVERAGE!r}")
    return schemathesis.Config.from_dict(
        {
            "seed": SEED,
            "generation": {
                "max-examples": EXAMPLES,
                "deterministic": SEED == 0,
                "mode": "all",  # valid and invalid requests
                "database": "none",  # no replay of an earlier run's failures: CI stays fixed
                "with-security-parameters": False,  # the token comes with every call (AUTH)
            },
            "phases": {"coverage": {"generation": {"mode": COVERAGE}}},
        }
    )


def no_server_error(ctx: Any, response: Any, case: Any) -> bool | None:
    """schemathesis' not_a_server_error, except for the documented 503s."""
    allowed = DOCUMENTED_503.get((case.operation.method.upper(), case.operation.path))
    if response.status_code == 503 and allowed is not None and allowed in response.text:
        return None
    return not_a_server_error(ctx, response, case)


def check(case: Any) -> None:
    case.call_and_validate(headers=AUTH, checks=[no_server_error], timeout=30)


def load(service: Service) -> Any:
    return schemathesis.openapi.from_url(service.url + "/openapi.json", config=config())


def service_tests(name: str) -> tuple[Any, Any]:
    """Service ``name``'s schema, as the module-scoped fixture ``<name>_api``, and its test."""

    @pytest.fixture(scope="module", name=f"{name}_api")
    def api(request: pytest.FixtureRequest) -> Any:
        return load(request.getfixturevalue(name))

    @schemathesis.pytest.from_fixture(f"{name}_api").parametrize()
    def test(case: Any) -> None:
        check(case)

    return api, test


memory_api, test_memory = service_tests("memory")
teacher_api, test_teacher = service_tests("teacher")
student_api, test_student = service_tests("student")
trainer_api, test_trainer = service_tests("trainer")
dashboard_api, test_dashboard = service_tests("dashboard")
