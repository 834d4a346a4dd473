"""Schemathesis against the app's own OpenAPI: every operation, >= 1000 generated requests.

The app runs in process (``schemathesis.openapi.from_asgi``) on a fresh temporary store:
no port, no subprocess, and a 5xx surfaces here with its traceback (Starlette re-raises
the exception after sending the 500). The real uvicorn server is exercised by
``tests/robustness/load.py``.

Every response is checked for: no 5xx (``not_a_server_error``), the body conforms to the
declared schema (``response_schema_conformance``), the status is documented
(``status_code_conformance``), the content type is documented
(``content_type_conformance``), and every 4xx body carries a string ``code``.

Generation per operation: schemathesis's positive mode (schema-valid input) and negative
mode (schema-violating input), plus, for POST /plan, hypothesis-built requests that
the planner accepts (schemathesis rarely hits the server's duration window, so most of
its plans are refused before planning) and, for the two GET /plans routes, the ids of
plans really stored (with generated ``Range`` headers), so the 200/206 bodies are checked too.

Bounds: hypothesis ``max_examples`` per run, ``deadline=None`` (one arm plan is a
~2-4 s full-dynamics validation), and a wall-clock budget for the module
(``HOLOPLAN_FUZZ_BUDGET_S``, default 420 s): once spent, remaining examples send
nothing and the count assertions fail loudly. The app's ``max_samples`` is lowered to
2001 so one generated plan costs at most ~0.2 s (chained) instead of ~3-16 s at the
default 100001 samples; the ``too_many_samples`` refusal is still exercised.

Bugs it found are fixed and kept as regression tests (see docs/reliability.md).
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import pytest

schemathesis = pytest.importorskip("schemathesis")

from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.app import create_app  # noqa: E402
from service.settings import Settings  # noqa: E402

OPERATIONS = (
    ("POST", "/plan"),
    ("GET", "/plans/{plan_id}"),
    ("GET", "/plans/{plan_id}/log.mcap"),
    ("GET", "/plans/{plan_id}/figure.{fmt}"),
    ("GET", "/plans/{plan_id}/arm.urdf"),
    ("GET", "/plans/{plan_id}/arm.mjcf"),
    ("GET", "/plans/{plan_id}/trajectory.csv"),
    ("GET", "/healthz"),
)
"""Every operation of the schema (test_every_operation_is_covered keeps this honest)."""

CHECKS = [
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
    content_type_conformance,
]

MIN_TOTAL_REQUESTS = 1000
"""The module must send at least this many generated requests."""

BUDGET_S = float(os.environ.get("HOLOPLAN_FUZZ_BUDGET_S", "420"))
"""Wall-clock budget of the whole module, s; examples after it send nothing."""

SCALE = float(os.environ.get("HOLOPLAN_FUZZ_SCALE", "1"))
"""Multiplies every run's max_examples, for deeper local runs (minimums stay the same)."""

REQUEST_TIMEOUT_S = 60.0
"""Bound on one in-process request (an arm plan takes ~2-4 s)."""


MAX_SAMPLES = 2001
"""The app's max_samples here: bounds the cost of one generated plan."""

# (operation, run) -> (max_examples, minimum requests the run must have sent).
# A run's minimum is below max_examples because hypothesis stops early when a
# strategy's space is exhausted (GET /healthz has no inputs; "stored" GET /plans/{id}
# has three) or examples are rejected.
RUNS: dict[tuple[str, str], tuple[int, int]] = {
    ("POST /plan", "positive"): (400, 350),
    ("POST /plan", "negative"): (300, 250),
    ("POST /plan", "planned_chained"): (150, 130),
    ("POST /plan", "planned_arm"): (6, 6),
    ("GET /plans/{plan_id}", "positive"): (200, 150),
    ("GET /plans/{plan_id}", "stored"): (10, 3),
    ("GET /plans/{plan_id}/log.mcap", "positive"): (200, 150),
    ("GET /plans/{plan_id}/log.mcap", "stored"): (150, 100),
    ("GET /plans/{plan_id}/figure.{fmt}", "positive"): (100, 60),
    ("GET /plans/{plan_id}/figure.{fmt}", "negative"): (60, 30),
    ("GET /plans/{plan_id}/arm.urdf", "positive"): (40, 20),
    ("GET /plans/{plan_id}/arm.mjcf", "positive"): (40, 20),
    ("GET /plans/{plan_id}/trajectory.csv", "positive"): (40, 20),
    ("GET /healthz", "positive"): (5, 1),
}
assert sum(minimum for _, minimum in RUNS.values()) >= MIN_TOTAL_REQUESTS

NOT_NEGATABLE = {
    "GET /plans/{plan_id}": "plan_id is declared as any non-empty string",
    "GET /plans/{plan_id}/log.mcap": "plan_id and the Range header are declared as any string",
    "GET /plans/{plan_id}/arm.urdf": "plan_id is declared as any non-empty string",
    "GET /plans/{plan_id}/arm.mjcf": "plan_id is declared as any non-empty string",
    "GET /plans/{plan_id}/trajectory.csv": "plan_id is declared as any non-empty string",
    "GET /healthz": "it has no inputs",
}
"""Operations whose schema leaves schemathesis nothing to violate (positive mode already
sends arbitrary strings there, i.e. malformed ids and ranges)."""

SENT: Counter[tuple[str, str]] = Counter()
"""Requests actually sent, per (operation, run)."""
STATUSES: Counter[tuple[str, str, int]] = Counter()
"""Responses per (operation, run, status)."""
_CLOCK: dict[str, float] = {}
"""When the module's first test started (not import time: collection precedes the runs)."""


@pytest.fixture(scope="module", autouse=True)
def _budget_clock() -> None:
    _CLOCK.setdefault("start", time.monotonic())


def _elapsed() -> float:
    return time.monotonic() - _CLOCK.get("start", time.monotonic())


SEED_PLANS = [
    {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0},
    {
        "system": "chained_form",
        "start": [0.5, -1, 2],
        "goal": [-1, 2, -3],
        "duration": 2.0,
        "holonomy": {"form": "47", "sign": "lower"},
        "phase_order": ["xi3", "xi1", "xi2"],
        "sample_rate": 20.0,
    },
    {
        "system": "manipulator",
        "start": {"x": 0, "y": 0, "theta": 0},
        "goal": {"x": 1, "y": 1, "theta": 0},
        "duration": 3.0,
        "holonomy": {"form": "48", "sign": "upper"},
        "sample_rate": 2.0,
    },
]
"""Plans stored before fuzzing, so GET routes can be fuzzed on ids that exist."""


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory: pytest.TempPathFactory) -> Any:
    store = tmp_path_factory.mktemp("fuzz") / "store"
    return create_app(Settings(store_path=store, max_samples=MAX_SAMPLES))


@pytest.fixture(scope="module")
def schema(fuzz_app: Any) -> Any:
    return schemathesis.openapi.from_asgi("/openapi.json", fuzz_app)


@pytest.fixture(scope="module")
def stored_ids(fuzz_app: Any) -> list[str]:
    client = TestClient(fuzz_app)
    ids = []
    for request in SEED_PLANS:
        response = client.post("/plan", json=request)
        assert response.status_code == 200, response.text
        ids.append(response.json()["id"])
    return ids


def _within_budget() -> bool:
    return _elapsed() < BUDGET_S


def _send(case: Any, op: str, run: str) -> None:
    """Call the app with ``case``, run every check, count it."""
    if not _within_budget():
        return
    response = case.call(timeout=REQUEST_TIMEOUT_S)
    SENT[(op, run)] += 1
    STATUSES[(op, run, response.status_code)] += 1
    case.validate_response(response, checks=CHECKS)
    if response.status_code >= 400:
        body = response.json()
        assert isinstance(body, dict), response.text
        assert isinstance(body.get("code"), str) and body["code"], response.text
        assert set(body) >= {"code", "detail"}, response.text


def _fuzz(strategy: st.SearchStrategy[Any], op: str, run: str) -> None:
    max_examples, minimum = RUNS[(op, run)]
    max_examples = max(1, round(max_examples * SCALE))

    @settings(
        max_examples=max_examples,
        deadline=None,
        database=None,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.filter_too_much,
            HealthCheck.data_too_large,
        ],
    )
    @given(case=strategy)
    def run_case(case: Any) -> None:
        _send(case, op, run)

    run_case()
    assert _within_budget(), f"time budget of {BUDGET_S} s spent during {op} {run}"
    assert SENT[(op, run)] >= minimum, (op, run, SENT[(op, run)])


def test_every_operation_is_covered(schema: Any) -> None:
    found = {tuple(result.ok().label.split(" ", 1)) for result in schema.get_all_operations()}
    assert found == set(OPERATIONS)


@pytest.mark.parametrize(("method", "path"), OPERATIONS)
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_generated(schema: Any, method: str, path: str, mode: GenerationMode) -> None:
    op = f"{method} {path}"
    run = mode.value
    if mode is GenerationMode.NEGATIVE and op in NOT_NEGATABLE:
        pytest.skip(f"no negative cases for {op}: {NOT_NEGATABLE[op]}")
    _fuzz(schema[path][method].as_strategy(mode), op, run)


finite = st.floats(min_value=-5, max_value=5, allow_nan=False, allow_infinity=False)
forms = st.sampled_from(["42", "43", "44", "45", "47", "48", "49", "50"])
signs = st.sampled_from(["upper", "lower"])
orders = st.permutations(["xi1", "xi2", "xi3"])


@st.composite
def chained_requests(draw: Callable[..., Any]) -> dict[str, Any]:
    """Chained-form requests inside the server's limits, with every option varied."""
    request: dict[str, Any] = {
        "system": "chained_form",
        "start": draw(st.lists(finite, min_size=3, max_size=3)),
        "goal": draw(st.lists(finite, min_size=3, max_size=3)),
        "duration": draw(st.floats(0.01, 50.0)),
    }
    if draw(st.booleans()):
        request["holonomy"] = {"form": draw(forms), "sign": draw(signs)}
    if draw(st.booleans()):
        request["ratio"] = draw(st.floats(0.05, 20.0))
    if draw(st.booleans()):
        request["phase_order"] = draw(orders)
    rate_cap = (MAX_SAMPLES - 1) / request["duration"]
    request["sample_rate"] = draw(st.floats(0.1, max(0.2, min(200.0, rate_cap))))
    if draw(st.booleans()):
        request["validation"] = {
            "rtol": draw(st.floats(1e-12, 1e-6)),
            "atol": draw(st.floats(1e-12, 1e-6)),
            "tolerance": draw(st.floats(1e-9, 0.5)),
        }
    return request


@st.composite
def arm_requests(draw: Callable[..., Any]) -> dict[str, Any]:
    """Arm requests near the paper's workspace, sampled sparsely (each costs ~2-4 s)."""
    pose = st.fixed_dictionaries(
        {
            "x": st.floats(-0.2, 1.2),
            "y": st.floats(-0.2, 1.2),
            "theta": st.floats(-math.pi / 3, math.pi / 3),
        }
    )
    return {
        "system": "manipulator",
        "start": draw(pose),
        "goal": draw(pose),
        "duration": draw(st.floats(1.0, 5.0)),
        "holonomy": {"form": draw(forms), "sign": draw(signs)},
        "sample_rate": draw(st.floats(0.5, 4.0)),
        "elbow": draw(st.sampled_from(["up", "down"])),
    }


@pytest.mark.parametrize(
    ("run", "bodies"), [("planned_chained", chained_requests()), ("planned_arm", arm_requests())]
)
def test_planned_requests(schema: Any, run: str, bodies: st.SearchStrategy[Any]) -> None:
    op = schema["/plan"]["POST"]
    cases = bodies.map(lambda body: op.Case(body=body, media_type="application/json"))
    _fuzz(cases, "POST /plan", run)


offsets = st.integers(0, 200_000) | st.integers(0, 2_000)
well_formed_ranges = (
    st.builds("bytes={}-{}".format, offsets, offsets)
    | st.builds("bytes=-{}".format, offsets)
    | st.builds("bytes={}-".format, offsets)
)
"""Range headers in the served syntax (schemathesis's own strings are almost all 416s)."""


@pytest.mark.parametrize("path", ["/plans/{plan_id}", "/plans/{plan_id}/log.mcap"])
def test_stored_plans(schema: Any, stored_ids: list[str], path: str) -> None:
    operation = schema[path]["GET"]
    ids = st.sampled_from(stored_ids)
    cases = ids.flatmap(lambda pid: operation.as_strategy(path_parameters={"plan_id": pid}))
    if path.endswith("log.mcap"):
        cases = cases | st.tuples(ids, well_formed_ranges).flatmap(
            lambda pr: operation.as_strategy(
                path_parameters={"plan_id": pr[0]}, headers={"range": pr[1]}
            )
        )
    _fuzz(cases, f"GET {path}", "stored")


@pytest.mark.parametrize("body", [b"\xff\x16", b'{"system":"chained_form","x":"\xe9"}'])
def test_non_utf8_body_is_json_invalid(fuzz_app: Any, body: bytes) -> None:
    """Schemathesis's negative mode found these answered 400 bad_request (fixed c107f26)."""
    response = TestClient(fuzz_app).post(
        "/plan", content=body, headers={"Content-Type": "application/json"}
    )
    assert (response.status_code, response.json()["code"]) == (422, "json_invalid")


def test_plan_timeout_is_declared(schema: Any) -> None:
    """Was undeclared (fixed c107f26); the 503 itself is tested in test_errors.py."""
    assert "503" in schema.raw_schema["paths"]["/plan"]["post"]["responses"]


ROD = {"length": 1.0, "mass": 1.0, "com": 0.5, "inertia": 1 / 12}
EXTREME_ARMS = {
    # Arm.percussion: (I3 + m3 d3**2) / (m3 d3); d3**2 overflows -> OverflowError.
    "link3_com_1e155": SEED_PLANS[2]
    | {"arm": {"links": [ROD, ROD, {"length": 0.6, "mass": 0.6, "com": 1e155, "inertia": 0.0045}]}},
    # Arm.percussion: m3 d3 underflows to 0 -> ZeroDivisionError.
    "link3_mass_com_1e-200": SEED_PLANS[2]
    | {
        "arm": {"links": [ROD, ROD, {"length": 0.6, "mass": 1e-200, "com": 1e-200, "inertia": 0.0}]}
    },
    # mass_matrix: l1**2 overflows -> OverflowError (found by hypothesis; a hold, u = 0).
    "mass_matrix_l1_7e307": {
        "system": "manipulator",
        "start": {"q": [0.1, -5.2664297415827334e225, -2.983995722395747e-137]},
        "goal": {"q": [0.1, -5.2664297415827334e225, -2.983995722395747e-137]},
        "duration": 0.95,
        "sample_rate": 1.0,
        "arm": {
            "links": [
                {"length": 7.398040162412658e307, "mass": 1.0, "com": 0.749, "inertia": 0.836},
                {"length": 6.778637911848836e-4, "mass": 0.464, "com": 8.9e-19, "inertia": 0.0},
                {"length": 1.5704300033081798e308, "mass": 0.45, "com": 1.208, "inertia": 7e-4},
            ],
            "base": [-1.8482658020411365e-199, -2.4887357179761456e-84],
        },
    },
}


@pytest.mark.parametrize("name", list(EXTREME_ARMS))
def test_extreme_links_are_a_4xx(fuzz_app: Any, name: str) -> None:
    client = TestClient(fuzz_app, raise_server_exceptions=False)
    response = client.post("/plan", json=EXTREME_ARMS[name])
    assert response.status_code == 422, response.text


def test_total_request_count() -> None:
    """Runs last (pytest keeps file order): the module sent >= MIN_TOTAL_REQUESTS."""
    total = sum(SENT.values())
    print(f"\nschemathesis: {total} requests in {_elapsed():.0f} s")
    for key, count in sorted(SENT.items()):
        print(f"  {key[0]:34} {key[1]:16} {count}")
    for key, count in sorted(STATUSES.items()):
        print(f"  {key[0]:34} {key[1]:16} HTTP {key[2]}: {count}")
    if len(SENT) < len(RUNS):
        pytest.skip("only part of the module ran (selected with -k?)")
    assert total >= MIN_TOTAL_REQUESTS
