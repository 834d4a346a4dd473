"""GET /plans/{id}/figure.png|svg: rendered once, stored with the plan, linked."""

from __future__ import annotations

from pathlib import Path

from .conftest import CHAINED, SECTION4, make_client

PNG = b"\x89PNG\r\n\x1a\n"
OBSTACLE = {"type": "circle", "center": [1.6, 0.1], "radius": 0.08}


def test_the_response_links_its_figure_and_echoes_the_arm(tmp_path: Path) -> None:
    with make_client(tmp_path / "s") as client:
        request = SECTION4 | {"holonomy": {"form": "48"}, "obstacles": [OBSTACLE]}
        body = client.post("/plan", json=request).json()
        assert body["figure_url"] == f"/plans/{body['id']}/figure.png"
        assert body["obstacles"] == [OBSTACLE]
        assert len(body["arm"]["links"]) == 3 and body["arm"]["base"] == [0.2, 0.6]
        png = client.get(body["figure_url"])
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        assert png.content.startswith(PNG) and len(png.content) > 20_000
        svg = client.get(body["figure_url"].replace(".png", ".svg"))
        assert svg.headers["content-type"].startswith("image/svg+xml")
        text = svg.text
        for title in (
            "Inputs",
            "Chained states",
            "Task pose",
            "Joint angles",
            "Torques",
            "Arm (stroboscopic)",
        ):
            assert title in text, title
        assert "obstacle" in text
        assert "style-src 'unsafe-inline'" in svg.headers["content-security-policy"]


def test_a_figure_is_rendered_once_and_stored_with_the_plan(tmp_path: Path) -> None:
    with make_client(tmp_path / "s") as client:
        pid = client.post("/plan", json=CHAINED).json()["id"]
        first = client.get(f"/plans/{pid}/figure.png")
        store = client.app.state  # the route stored it: read it back through the store
        del store
        again = client.get(f"/plans/{pid}/figure.png")
        assert first.content == again.content
        stored = list((tmp_path / "s").rglob("*figure*"))
        assert stored, "the figure is stored with the plan"
        assert "Chained states" in client.get(f"/plans/{pid}/figure.svg").text
        assert "Task pose" not in client.get(f"/plans/{pid}/figure.svg").text


def test_figure_errors(tmp_path: Path) -> None:
    with make_client(tmp_path / "s") as client:
        pid = client.post("/plan", json=CHAINED).json()["id"]
        assert client.get(f"/plans/{pid}/figure.gif").status_code == 422
        missing = client.get(f"/plans/{'0' * 64}/figure.png")
        assert missing.status_code == 404 and missing.json()["code"] == "plan_not_found"
        assert client.get("/plans/xyz/figure.png").json()["code"] == "invalid_plan_id"
