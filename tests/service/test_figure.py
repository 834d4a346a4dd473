"""service.figure: plan figures as PNG and SVG, like the paper's Figs. 5-11."""

from __future__ import annotations

import copy
import io
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic
import pytest
from PIL import Image

from planner.arm.manipulator import Arm, arm_points
from planner.options.obstacles import Circle, outline
from service import schemas
from service.figure import FIGURE_SIZE, PNG_DPI, render_figure
from service.planning import _dense, figure, plan_id, plan_request
from service.settings import Settings

EXAMPLES = Path(__file__).parents[2] / "service" / "examples"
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
FEEDBACK_TITLE = "Closed loop vs reference"
OBSTACLE = {"type": "circle", "center": [1.6, 0.1], "radius": 0.08}


def _example(name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((EXAMPLES / f"{name}_response.json").read_text())
    return data


def _plan(store: Path, body: dict[str, Any]) -> dict[str, Any]:
    request = pydantic.TypeAdapter(schemas.PlanRequest).validate_python(body)
    return plan_request(request, Settings(store_path=store), plan_id(request)).data()


@pytest.fixture(scope="module")
def plans(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Both examples (few samples) and richer plans made in process (100 Hz)."""
    store = tmp_path_factory.mktemp("figure") / "store"
    section4 = {
        "system": "manipulator",
        "start": {"x": 0, "y": 0, "theta": 0},
        "goal": {"x": 1, "y": 1, "theta": 0},
        "duration": 3.0,
        "holonomy": {"form": "48"},
    }
    return {
        "chained_example": _example("chained"),
        "arm_example": _example("manipulator"),
        "chained": _plan(
            store,
            {"system": "chained_form", "start": [0, 0, 0], "goal": [1, 1, 1], "duration": 4.0},
        ),
        "arm_obstacle": _plan(store, {**section4, "obstacles": [OBSTACLE]}),
        "refined": _plan(
            store,
            {
                "system": "chained_form",
                "start": [0, 0, 0],
                "goal": [1, 1, 1],
                "duration": 4.0,
                "refine": True,
            },
        ),
    }


_RENDERS: dict[tuple[str, str], bytes] = {}


def _render(plans: dict[str, dict[str, Any]], name: str, fmt: Literal["png", "svg"]) -> bytes:
    """One render per plan and format for the tests that only read it (~1 s each)."""
    if (name, fmt) not in _RENDERS:
        _RENDERS[name, fmt] = render_figure(plans[name], fmt)
    return _RENDERS[name, fmt]


def _svg_text(svg: bytes) -> str:
    text = svg.decode("utf-8")
    assert text.lstrip().startswith("<?xml")
    assert "<text" in text, "svg.fonttype none keeps text as <text>"
    return text


def _with_feedback(plan: dict[str, Any]) -> dict[str, Any]:
    """The plan with a fabricated ``feedback`` field: the plan's samples as the reference
    and a closed loop that starts off by 0.05 rad and converges."""
    out = copy.deepcopy(plan)
    traj = plan["trajectory"]
    t = np.asarray(traj["t"][:-1])
    ref = np.hstack([np.asarray(traj["q"]), np.asarray(traj["q_dot"])])
    decay = 0.05 * np.exp(-3.0 * np.append(t, plan["duration"]))[:, None]
    x = ref + decay * np.array([1.0, -1.0, 0.5, 0.0, 0.0, 0.0])
    out["feedback"] = {
        "t": t.tolist(),
        "state_ref": ref[:-1].tolist(),
        "closed_loop": {"states": x.tolist(), "torques": np.asarray(traj["tau"][:-1]).tolist()},
    }
    return out


@pytest.mark.parametrize("name", ["chained_example", "arm_example", "chained", "arm_obstacle"])
def test_png_is_a_full_size_image_with_content(plans: dict[str, dict[str, Any]], name: str) -> None:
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
def test_svg_of_the_chained_form_has_its_panels(
    plans: dict[str, dict[str, Any]], name: str
) -> None:
    text = _svg_text(_render(plans, name, "svg"))
    for title in CHAINED_TITLES:
        assert title in text
    for title in ("Task pose", "Arm (stroboscopic)", FEEDBACK_TITLE):
        assert title not in text
    assert "<dc:date>" not in text


@pytest.mark.parametrize("name", ["arm_example", "arm_obstacle"])
def test_svg_of_the_arm_has_its_panels(plans: dict[str, dict[str, Any]], name: str) -> None:
    text = _svg_text(_render(plans, name, "svg"))
    for title in ARM_TITLES:
        assert title in text
    assert FEEDBACK_TITLE not in text
    assert "<dc:date>" not in text


def test_few_samples_are_said_so(plans: dict[str, dict[str, Any]]) -> None:
    assert "Torques (4 samples)" in _render(plans, "arm_example", "svg").decode()
    assert "samples)" not in _render(plans, "arm_obstacle", "svg").decode()


@pytest.mark.parametrize("fmt", ["png", "svg"])
@pytest.mark.parametrize("name", ["chained_example", "arm_obstacle"])
def test_same_plan_same_bytes(
    plans: dict[str, dict[str, Any]], name: str, fmt: Literal["png", "svg"]
) -> None:
    assert render_figure(plans[name], fmt) == _render(plans, name, fmt)


def test_renders_in_threads_match_serial_renders(plans: dict[str, dict[str, Any]]) -> None:
    jobs: list[tuple[str, Literal["png", "svg"]]] = [
        ("chained_example", "svg"),
        ("arm_example", "png"),
        ("arm_example", "svg"),
    ]
    serial = [_render(plans, n, f) for n, f in jobs]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(lambda job: render_figure(plans[job[0]], job[1]), jobs))
    assert threaded == serial


def test_refined_plan_renders_without_phases(plans: dict[str, dict[str, Any]]) -> None:
    plan = plans["refined"]
    assert plan["schedule"]["phases"] == [] and plan["schedule"]["chebyshev"]
    text = _svg_text(_render(plans, "refined", "svg"))
    assert "refined (Chebyshev)" in text
    assert "hol. 1" not in text, "no phase names"
    assert Image.open(io.BytesIO(_render(plans, "refined", "png"))).size == (WIDTH, HEIGHT)


def test_phases_are_named_on_the_inputs(plans: dict[str, dict[str, Any]]) -> None:
    text = _render(plans, "chained", "svg").decode()
    assert "hol. 1" in text and "hol. 2" in text
    assert "refined (Chebyshev)" not in text


@pytest.mark.parametrize("name", ["arm_example", "arm_obstacle"])
def test_feedback_adds_the_closed_loop_panel(plans: dict[str, dict[str, Any]], name: str) -> None:
    plan = _with_feedback(plans[name])
    text = _svg_text(render_figure(plan, "svg"))
    assert FEEDBACK_TITLE in text
    for title in ARM_TITLES[:-2]:  # the chained-form extras make room for it
        assert title in text
    assert "Arm (stroboscopic)" in text
    assert "max |error| = 0.05" in text
    png = render_figure(plan, "png")
    assert Image.open(io.BytesIO(png)).size == (WIDTH, HEIGHT)
    assert png != _render(plans, name, "png")


def test_feedback_on_the_chained_form(plans: dict[str, dict[str, Any]]) -> None:
    plan = plans["chained"]
    traj = plan["trajectory"]
    ref = np.hstack([np.asarray(traj["xi"]), np.asarray(traj["xi_dot"])])
    fed = {
        **plan,
        "feedback": {
            "t": traj["t"][:-1],
            "state_ref": ref[:-1].tolist(),
            "closed_loop": {"states": ref.tolist(), "torques": [[0.0, 0.0]] * (len(ref) - 1)},
        },
    }
    text = _svg_text(render_figure(fed, "svg"))
    assert FEEDBACK_TITLE in text
    for title in CHAINED_TITLES:
        assert title in text


def test_given_arm_points_and_obstacles(plans: dict[str, dict[str, Any]]) -> None:
    plan = plans["arm_obstacle"]
    points = arm_points(Arm(), np.asarray(plan["trajectory"]["q"]))
    assert np.allclose(points[:, 3], np.asarray(plan["trajectory"]["chi"])[:, :2], atol=1e-9)
    drawn = render_figure(plan, "svg", arm_points=points)
    # without arm points only the centre-of-percussion path is drawn: no base, no links
    bare = _render(plans, "arm_obstacle", "svg")
    assert ">base</text>" in drawn.decode() and ">base</text>" not in bare.decode()
    circle = outline(Circle(center=(1.6, 0.1), radius=0.08))
    with_obstacle = render_figure(plan, "svg", arm_points=points, obstacles=[circle])
    assert "obstacle" in with_obstacle.decode() and "obstacle" not in drawn.decode()


def test_bad_arguments_are_refused(plans: dict[str, dict[str, Any]]) -> None:
    with pytest.raises(ValueError, match="fmt"):
        render_figure(plans["chained_example"], "pdf")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="arm_points"):
        render_figure(plans["arm_example"], "png", arm_points=np.zeros((3, 5, 2)))


@pytest.mark.parametrize("name", ["chained_example", "chained", "arm_obstacle", "refined"])
def test_the_dense_curves_are_the_plan(plans: dict[str, dict[str, Any]], name: str) -> None:
    """The planner's dense evaluation (what service.planning.figure draws) passes through
    the response's own samples, exactly."""
    plan = plans[name]
    dense = _dense(plan)
    t = dense.t
    assert t[0] == 0.0 and t[-1] == plan["duration"] and np.all(np.diff(t) > 0)
    samples = np.asarray(plan["trajectory"]["t"])
    for i in range(3):
        drawn = np.interp(samples, t, dense.xi[:, i])
        assert np.allclose(drawn, np.asarray(plan["trajectory"]["xi"])[:, i], atol=1e-6)
    assert np.allclose(dense.xi[-1], plan["final_state"]["xi"], atol=1e-12)
    png = figure(plan, "png")
    assert png.startswith(b"\x89PNG") and png == figure(plan, "png")


def test_importing_the_module_does_not_import_matplotlib() -> None:
    code = "import sys, service.figure; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
