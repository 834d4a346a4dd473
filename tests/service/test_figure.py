"""service.artefacts.figure: plan figures as PNG and SVG, like the paper's Figs. 5-11."""

from __future__ import annotations

import dataclasses
import io
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic
import pytest
from PIL import Image

import planner
from service.artefacts.figure import (
    FIGURE_GRID,
    FIGURE_SIZE,
    PNG_DPI,
    STROBE_POSES,
    _Plan,
    _saturated,
    _seconds,
    render_figure,
)
from service.contract import PlanRequest
from service.planning import PlanOutcome, plan_id, plan_request
from service.settings import Settings

from . import conftest
from .conftest import CHAINED

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
WIDTH, HEIGHT = round(FIGURE_SIZE[0] * PNG_DPI), round(FIGURE_SIZE[1] * PNG_DPI)

CHAINED_TITLES = ("Inputs", "Chained states", "Chained velocities", "Path in (ξ1, ξ2)")
ARM_TITLES = (
    "Inputs",
    "Chained states",
    "Task pose",
    "Joint angles",
    "Torques",
    "Joint speeds",
    "Arm (stroboscopic)",
)
FEEDBACK_TITLE = "Tracking error: max-norm of the position error (log)"
GAINS_TITLE = "Gain norms (Frobenius"
OBSTACLE = {"type": "circle", "center": [1.6, 0.1], "radius": 0.08}
SECTION4 = {k: v for k, v in conftest.SECTION4.items() if k != "sample_rate"} | {
    "holonomy": {"form": "48"}
}

Plan = tuple[planner.Solution, bool]
"""A solution and its validation's verdict: what render_figure draws."""


def _plan(store: Path, body: dict[str, Any]) -> PlanOutcome:
    request = pydantic.TypeAdapter(PlanRequest).validate_python(body)
    return plan_request(request, Settings(store_path=store), plan_id(request))


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, PlanOutcome]:
    """The OpenAPI examples' requests (1 Hz, few samples) and richer plans (100 Hz)."""
    store = tmp_path_factory.mktemp("figure") / "store"
    return {
        "chained_example": _plan(store, CHAINED | {"sample_rate": 1.0}),
        "arm_example": _plan(
            store, SECTION4 | {"holonomy": {"form": "48", "sign": "upper"}, "sample_rate": 1.0}
        ),
        "chained": _plan(store, CHAINED),
        "arm_obstacle": _plan(store, {**SECTION4, "obstacles": [OBSTACLE]}),
        "arm": _plan(store, SECTION4),
        "refined": _plan(store, CHAINED | {"refine": True}),
        "arm_feedback": _plan(store, SECTION4 | {"feedback": {"rate": 200}}),
        "chained_feedback": _plan(store, CHAINED | {"feedback": {"rate": 200}}),
        "arm_robustness": _plan(
            store,
            SECTION4
            | {"feedback": {"rate": 200}, "robustness": {"samples": 8, "seed": 3, "q0": 0.01}},
        ),
    }


@pytest.fixture(scope="module")
def plans(outcomes: dict[str, PlanOutcome]) -> dict[str, Plan]:
    return {name: (o.solution, o.validation.passed) for name, o in outcomes.items()}


_RENDERS: dict[tuple[str, str], bytes] = {}


def _render(plans: dict[str, Plan], name: str, fmt: Literal["png", "svg"]) -> bytes:
    """One render per plan and format for the tests that only read it (~1 s each)."""
    if (name, fmt) not in _RENDERS:
        _RENDERS[name, fmt] = render_figure(*plans[name], fmt)
    return _RENDERS[name, fmt]


def _svg_text(svg: bytes) -> str:
    text = svg.decode("utf-8")
    assert text.lstrip().startswith("<?xml")
    assert "<text" in text, "svg.fonttype none keeps text as <text>"
    return text


@pytest.mark.parametrize("name", ["chained_example", "arm_example", "chained", "arm_obstacle"])
def test_png_is_a_full_size_image_with_content(plans: dict[str, Plan], name: str) -> None:
    png = _render(plans, name, "png")
    assert png.startswith(PNG_SIGNATURE)
    image = Image.open(io.BytesIO(png))
    assert image.format == "PNG"
    assert image.size == (WIDTH, HEIGHT)
    pixels = np.asarray(image.convert("RGB"), dtype=np.float64)
    assert pixels.std() > 20.0, "not blank"
    colours = np.unique(pixels.reshape(-1, 3), axis=0)
    assert len(colours) > 50, "lines of several colours, antialiased"
    assert image.info.get("Software") is None


@pytest.mark.parametrize("name", ["chained_example", "chained", "refined"])
def test_svg_of_the_chained_form_has_its_panels(plans: dict[str, Plan], name: str) -> None:
    text = _svg_text(_render(plans, name, "svg"))
    for title in CHAINED_TITLES:
        assert title in text
    for title in ("Task pose", "Arm (stroboscopic)", FEEDBACK_TITLE):
        assert title not in text
    assert "<dc:date>" not in text


@pytest.mark.parametrize("name", ["arm_example", "arm_obstacle"])
def test_svg_of_the_arm_has_its_panels(plans: dict[str, Plan], name: str) -> None:
    text = _svg_text(_render(plans, name, "svg"))
    for title in ARM_TITLES:
        assert title in text
    assert FEEDBACK_TITLE not in text
    assert "<dc:date>" not in text


def test_few_samples_are_said_so(plans: dict[str, Plan]) -> None:
    assert "Torques (4 samples)" in _render(plans, "arm_example", "svg").decode()
    assert "samples)" not in _render(plans, "arm_obstacle", "svg").decode()


@pytest.mark.parametrize("fmt", ["png", "svg"])
@pytest.mark.parametrize("name", ["chained_example", "arm_obstacle"])
def test_same_plan_same_bytes(
    plans: dict[str, Plan], name: str, fmt: Literal["png", "svg"]
) -> None:
    assert render_figure(*plans[name], fmt) == _render(plans, name, fmt)


def test_renders_in_threads_match_serial_renders(plans: dict[str, Plan]) -> None:
    jobs: list[tuple[str, Literal["png", "svg"]]] = [
        ("chained_example", "svg"),
        ("arm_example", "png"),
        ("arm_example", "svg"),
    ]
    serial = [_render(plans, n, f) for n, f in jobs]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(lambda job: render_figure(*plans[job[0]], job[1]), jobs))
    assert threaded == serial


def test_refined_plan_renders_without_phases(outcomes: dict[str, PlanOutcome]) -> None:
    data = outcomes["refined"].data()
    assert data["schedule"]["phases"] == [] and data["schedule"]["chebyshev"]
    plans = {"refined": (outcomes["refined"].solution, True)}
    text = _svg_text(_render(plans, "refined", "svg"))
    assert "refined (Chebyshev)" in text
    assert "hol. 1" not in text, "no phase names"
    assert Image.open(io.BytesIO(_render(plans, "refined", "png"))).size == (WIDTH, HEIGHT)


def test_phases_are_named_on_the_inputs(plans: dict[str, Plan]) -> None:
    text = _render(plans, "chained", "svg").decode()
    assert "hol. 1" in text and "hol. 2" in text
    assert "refined (Chebyshev)" not in text


def test_validation_verdict_is_in_the_title(plans: dict[str, Plan]) -> None:
    solution, passed = plans["chained"]
    assert passed and "validation passed" in _render(plans, "chained", "svg").decode()
    assert "validation FAILED" in render_figure(solution, False, "svg").decode()


def test_feedback_adds_the_closed_loop_panel(plans: dict[str, Plan]) -> None:
    text = _svg_text(_render(plans, "arm_feedback", "svg"))
    assert FEEDBACK_TITLE in text
    for title in (*ARM_TITLES, "Chained velocities", "Path in (ξ1, ξ2)", GAINS_TITLE):
        assert title in text  # the chained panels stay
    assert "nominal closed loop: max " in text
    assert "Monte Carlo" not in text  # no robustness, no envelope
    png = _render(plans, "arm_feedback", "png")
    assert Image.open(io.BytesIO(png)).size == (WIDTH, HEIGHT)
    assert png != _render(plans, "arm", "png")


def test_feedback_on_the_chained_form(plans: dict[str, Plan]) -> None:
    text = _svg_text(_render(plans, "chained_feedback", "svg"))
    assert FEEDBACK_TITLE in text
    for title in (*CHAINED_TITLES, GAINS_TITLE):
        assert title in text


def test_the_arm_and_the_obstacles_are_drawn(plans: dict[str, Plan]) -> None:
    """The links (base marked) from the planner's arm points; the obstacle's outline."""
    solution, _ = plans["arm_obstacle"]
    assert isinstance(solution, planner.ArmSolution)
    points = planner.arm_points(solution.arm_plan.arm, solution.trajectory.q)
    assert np.allclose(points[:, 3], solution.trajectory.chi[:, :2], atol=1e-9)
    drawn = _render(plans, "arm_obstacle", "svg").decode()
    assert ">base</text>" in drawn and "obstacle" in drawn
    assert "obstacle" not in _render(plans, "arm_example", "svg").decode()


def test_bad_arguments_are_refused(plans: dict[str, Plan]) -> None:
    with pytest.raises(ValueError, match="fmt"):
        render_figure(*plans["chained_example"], "pdf")  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["chained_example", "chained", "arm_obstacle", "refined"])
def test_the_dense_curves_are_the_plan(outcomes: dict[str, PlanOutcome], name: str) -> None:
    """The planner's dense evaluation (what the figure draws) passes through the
    response's own samples, exactly, and the figure is the same every time."""
    outcome = outcomes[name]
    data = outcome.data()
    plan = _Plan.of(outcome.solution, outcome.validation.passed)
    t, _, xi, _ = plan.dense
    assert t.size >= FIGURE_GRID
    assert t[0] == 0.0 and t[-1] == data["duration"] and np.all(np.diff(t) > 0)
    samples = np.asarray(data["trajectory"]["t"])
    for i in range(3):
        drawn = np.interp(samples, t, xi[:, i])
        assert np.allclose(drawn, np.asarray(data["trajectory"]["xi"])[:, i], atol=1e-6)
    assert np.allclose(xi[-1], data["final_state"]["xi"], atol=1e-12)
    png = outcome.figure("png")
    assert png.startswith(b"\x89PNG") and png == outcome.figure("png")


def test_the_figure_draws_the_solution_not_a_copy(outcomes: dict[str, PlanOutcome]) -> None:
    """Another solution (here the plan's samples moved) draws another figure."""
    outcome = outcomes["chained_example"]
    solution = outcome.solution
    moved = dataclasses.replace(
        solution,
        trajectory=dataclasses.replace(solution.trajectory, xi=solution.trajectory.xi + 0.5),
    )
    assert render_figure(moved, True, "svg") != render_figure(solution, True, "svg")


def test_importing_the_module_does_not_import_matplotlib() -> None:
    code = "import sys, service.artefacts.figure; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_robustness_draws_its_envelope(plans: dict[str, Plan]) -> None:
    """The Monte Carlo's bands and worst samples, its count and seed said; the nominal
    curve is the loop report's own max position deviation."""
    text = _svg_text(_render(plans, "arm_robustness", "svg"))
    assert "Monte Carlo: 8 samples, seed 3" in text
    for label in ("MC closed p50-p95", "MC open p50-p95", "MC worst sample", "worst MC sample"):
        assert label in text
    solution, passed = plans["arm_robustness"]
    drawn = _Plan.of(solution, passed).tracking
    assert drawn is not None and drawn.envelope is not None
    tracking = solution.tracking
    assert tracking is not None and tracking.robustness is not None
    assert np.max(drawn.closed_error) == tracking.closed_loop.max_position_deviation
    assert np.max(drawn.open_error) == tracking.open_loop.max_position_deviation
    assert drawn.envelope.closed_loop.worst_index == tracking.robustness.worst.index


def test_strobe_marks_the_passive_joint_and_the_tool_point(plans: dict[str, Plan]) -> None:
    text = _svg_text(_render(plans, "arm_obstacle", "svg"))
    assert "joint 3 (passive)" in text and "tool point" in text
    assert 5 <= STROBE_POSES <= 7


def test_durations_are_rounded_in_titles() -> None:
    assert _seconds(5.43728) == "5.44"
    assert _seconds(3.0) == "3"
    assert _seconds(4.549) == "4.55"
    assert _seconds(0.4567) == "0.457"


def test_saturation_is_where_the_held_torque_sits_at_a_limit() -> None:
    torques = np.array([[1.0, 0.0], [5.0, -1.0], [0.0, -3.0], [-5.0, 2.9]])
    np.testing.assert_array_equal(
        _saturated(torques, np.array([5.0, 3.0])), [False, True, True, True]
    )
    np.testing.assert_array_equal(
        _saturated(torques, np.array([np.inf, 3.0])), [False, False, True, False]
    )
    assert _saturated(torques, np.array([np.inf, np.inf])) is None  # no limits: not drawn
