"""``holoplan`` (service/cli/): the files and errors of a plan are the service's.

Local mode against ``POST /plan`` of an in-process app (TestClient, same default settings):
response.json and log.mcap byte for byte, every refusal with the API's code, detail and
argument; ``--server`` against a real ``python -m service``; ``holoplan serve``; the
console script.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service import cli
from service.app import create_app
from service.cli import local as cli_local
from service.settings import Settings, get_settings
from tests.robustness.load import free_port, run_server
from tests.service.conftest import CHAINED, SECTION4

ARM_OBSTACLE = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "duration": 3.0,
    "holonomy": {"form": "48"},
    "sample_rate": 50.0,
    "obstacles": [{"type": "circle", "center": [1.6, 0.1], "radius": 0.08}],
}
UNREACHABLE = {
    "system": "manipulator",
    "start": {"x": 0, "y": 0, "theta": 0},
    "goal": {"x": 1, "y": 1, "theta": 0},
    "duration": 3.0,
    "holonomy": {"form": "42", "sign": "upper"},
}
SCRIPT = Path(sys.executable).parent / "holoplan"
"""The console script ``pip install -e .`` puts beside this Python."""
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SERVE_BOUND_S = 30.0


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[dict[str, str]]:
    """Default settings but a temporary store, for the CLI (and any server it starts)."""
    for name in list(os.environ):
        if name.startswith("HOLOPLAN_"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("HOLOPLAN_STORE_PATH", str(tmp_path / "cli-store"))
    get_settings.cache_clear()
    yield dict(os.environ)
    get_settings.cache_clear()


@pytest.fixture
def api(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(store_path=tmp_path / "s"))) as client:
        yield client


def post(api: TestClient, body: bytes) -> Any:
    return api.post("/plan", content=body, headers={"Content-Type": "application/json"})


def write_request(tmp_path: Path, request: dict[str, Any], name: str = "request.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(request))
    return path


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = cli.main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def error_line(err: str) -> dict[str, Any]:
    """The error JSON: the last line of stderr, one line."""
    line = err.strip().splitlines()[-1]
    parsed: dict[str, Any] = json.loads(line)
    return parsed


def figure_route(api: TestClient, pid: str, fmt: str) -> bytes | None:
    """The service's figure, where it serves figures (None before the route exists)."""
    response = api.get(f"/plans/{pid}/figure.{fmt}")
    return response.content if response.status_code == 200 else None


# ---------------------------------------------------------------------------- local mode


@pytest.mark.parametrize("request_body", [CHAINED, ARM_OBSTACLE], ids=["chained", "arm"])
def test_plan_writes_the_services_bytes(
    request_body: dict[str, Any],
    env: dict[str, str],
    api: TestClient,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = write_request(tmp_path, request_body)
    out = tmp_path / "new" / "out"  # created, parents too
    status, stdout, stderr = run(["plan", str(path), "--out", str(out)], capsys)
    assert status == 0, stderr

    served = post(api, path.read_bytes())
    assert served.status_code == 200
    body = (out / "response.json").read_bytes()
    assert body == served.content
    pid = json.loads(body)["id"]
    assert (out / "log.mcap").read_bytes() == api.get(f"/plans/{pid}/log.mcap").content

    png, svg = (out / "figure.png").read_bytes(), (out / "figure.svg").read_bytes()
    assert png.startswith(PNG_MAGIC)
    assert b"<svg" in svg[:2000]
    for fmt, data in (("png", png), ("svg", svg)):
        route = figure_route(api, pid, fmt)
        assert route is None or route == data
    # The exports are the routes' bytes (the arm's descriptions for an arm plan only).
    arm = request_body["system"] == "manipulator"
    exports = ["trajectory.csv", *(["arm.urdf", "arm.mjcf"] if arm else [])]
    for name in exports:
        assert (out / name).read_bytes() == api.get(f"/plans/{pid}/{name}").content, name
    # Atomic writes leave no temporary file behind.
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["figure.png", "figure.svg", "log.mcap", "response.json", *exports]
    )

    (line,) = stdout.splitlines()
    assert line.startswith(f"{pid} duration ")
    assert "validation passed" in line and str(out / "response.json") in line
    assert "planning..." in stderr and "done in" in stderr


def test_arm_figure_draws_the_request_geometry(
    env: dict[str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The renderer gets the request's solution: its arm's points and obstacles' outlines."""
    import numpy as np

    from service.artefacts.figure import _Arm
    from service.planning import pipeline

    calls: list[dict[str, Any]] = []

    def fake(solution: Any, passed: bool, fmt: str) -> bytes:
        calls.append({"solution": solution, "passed": passed, "fmt": fmt})
        return b"figure"

    monkeypatch.setattr(pipeline, "render_figure", fake)
    path = write_request(tmp_path, ARM_OBSTACLE)
    assert cli.main(["plan", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert [c["fmt"] for c in calls] == ["png", "svg"]
    assert all(c["passed"] for c in calls)
    drawn = _Arm.of(calls[0]["solution"])
    samples = len(calls[0]["solution"].times)
    assert np.asarray(drawn.points).shape == (samples, 5, 2)
    (outline,) = drawn.outlines
    assert np.allclose(np.hypot(outline[:, 0] - 1.6, outline[:, 1] - 0.1), 0.08)


def test_quiet_success_prints_nothing_on_stderr(
    env: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_request(tmp_path, SECTION4)
    status, stdout, stderr = run(["plan", str(path), "--out", str(tmp_path), "--quiet"], capsys)
    assert status == 0
    assert stderr == ""
    assert len(stdout.splitlines()) == 1


def test_stdin_through_the_console_script(
    env: dict[str, str], api: TestClient, tmp_path: Path
) -> None:
    body = json.dumps(CHAINED | {"goal": [1, -1, 0.5]}).encode()
    out = tmp_path / "stdin"
    done = subprocess.run(
        [str(SCRIPT), "plan", "-", "--out", str(out), "--quiet"],
        input=body,
        capture_output=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr.decode()
    assert done.stderr == b""
    assert (out / "response.json").read_bytes() == post(api, body).content


def test_utf16_json_is_accepted_as_by_the_api(
    env: dict[str, str], api: TestClient, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """validate_json takes UTF-8 only; the API (json.loads) also takes UTF-16/32."""
    monkeypatch.setattr(cli_local, "_figures", lambda *_: {})
    body = json.dumps(CHAINED).encode("utf-16")
    path = tmp_path / "utf16.json"
    path.write_bytes(body)
    assert cli.main(["plan", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert (tmp_path / "o" / "response.json").read_bytes() == post(api, body).content


# ---------------------------------------------------------------------------- errors

OBSTACLES_31_BAD = {**ARM_OBSTACLE, "obstacles": [{"type": "circle"}] * 31}
INVALID_BODIES = {
    "string_number": b'{"system":"chained_form","start":[0,0,0],"goal":[1,1,"1"],"duration":4}',
    "extra_field": json.dumps(CHAINED | {"colour": "red"}).encode(),
    "union_member": json.dumps(SECTION4 | {"start": {"q": [0, 0]}}).encode(),
    "unknown_system": b'{"system":"nope"}',
    "not_an_object": b"[]",
    "null": b"null",
    "nan": b'{"system":"chained_form","start":[0,0,0],"goal":[1,1,NaN],"duration":4}',
    "overflow": b'{"system":"chained_form","start":[0,0,0],"goal":[1,1,1e400],"duration":4}',
    "form_46": json.dumps(CHAINED | {"holonomy": {"form": "46"}}).encode(),
    "too_many_errors": json.dumps(OBSTACLES_31_BAD).encode(),
    "broken_json": b'{"system": "chained_form",',
    "blank": b"   ",
    "empty": b"",
    "not_utf8": b"\xff\xfe{",
    "too_large": b" " * (64 * 1024) + json.dumps(CHAINED).encode(),
    "duration_out_of_range": json.dumps(CHAINED | {"duration": 1e5}).encode(),
    "conflicting_options": json.dumps(CHAINED | {"select": "effort", "ratio": 2}).encode(),
    "too_many_samples": json.dumps(CHAINED | {"duration": 3000, "sample_rate": 1000}).encode(),
    "duration_required": json.dumps({k: v for k, v in CHAINED.items() if k != "duration"}).encode(),
    "unreachable_pose": json.dumps(SECTION4 | {"goal": {"x": 5, "y": 5, "theta": 0}}).encode(),
    "urdf_invalid": json.dumps(SECTION4 | {"arm": {"urdf": '<robot name="r"/>'}}).encode(),
}


@pytest.mark.parametrize("body", INVALID_BODIES.values(), ids=INVALID_BODIES.keys())
def test_refusals_are_the_apis(
    body: bytes,
    env: dict[str, str],
    api: TestClient,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / "bad.json"
    path.write_bytes(body)
    served = post(api, body)
    assert 400 <= served.status_code < 500
    status, stdout, stderr = run(["plan", str(path), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert status == 2
    assert stdout == ""
    assert len(stderr.splitlines()) == 1
    assert error_line(stderr) == served.json()
    assert list(error_line(stderr)) == ["code", "detail", "argument"]
    assert not (tmp_path / "o" / "response.json").exists()


def test_unreachable_motion(
    env: dict[str, str], api: TestClient, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_request(tmp_path, UNREACHABLE)
    status, _, stderr = run(["plan", str(path), "--out", str(tmp_path / "o")], capsys)
    assert status == 2
    error = error_line(stderr)
    assert error["code"] == "motion_unreachable"
    assert error == post(api, path.read_bytes()).json()


def test_timeout_is_exit_3(
    env: dict[str, str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("HOLOPLAN_REQUEST_TIMEOUT", "1e-9")
    get_settings.cache_clear()
    path = write_request(tmp_path, SECTION4)
    status, _, stderr = run(["plan", str(path), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert status == 3
    error = error_line(stderr)
    assert error["code"] == "plan_timeout" and error["argument"] is None
    assert "did not finish within the deadline" in error["detail"]
    assert not (tmp_path / "o" / "response.json").exists()


def test_io_errors_are_exit_1(
    env: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, _, stderr = run(["plan", str(tmp_path / "missing.json"), "-q"], capsys)
    assert status == 1
    assert error_line(stderr)["code"] == "request_unreadable"
    assert "missing.json" in error_line(stderr)["detail"]

    path = write_request(tmp_path, CHAINED)
    blocker = tmp_path / "file"
    blocker.write_text("")
    status, _, stderr = run(["plan", str(path), "--out", str(blocker / "sub"), "-q"], capsys)
    assert status == 1
    assert error_line(stderr)["code"] == "output_unwritable"

    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    status, _, stderr = run(["plan", str(path), "--server", url, "-q"], capsys)
    assert status == 1
    error = error_line(stderr)
    assert error["code"] == "server_unreachable" and url in error["detail"]


# ---------------------------------------------------------------------------- --server


def test_server_mode_writes_what_local_mode_writes(
    env: dict[str, str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    chained = write_request(tmp_path, CHAINED, "chained.json")
    arm = write_request(tmp_path, SECTION4, "arm.json")
    for path in (chained, arm):
        assert cli.main(["plan", str(path), "--out", str(tmp_path / f"local-{path.stem}")]) == 0
    capsys.readouterr()

    with run_server(tmp_path, store=tmp_path / "server-store", workers=1) as server:
        for path in (chained, arm):
            local, remote = tmp_path / f"local-{path.stem}", tmp_path / f"remote-{path.stem}"
            status, stdout, stderr = run(
                ["plan", str(path), "--server", server.url + "/", "--out", str(remote)], capsys
            )
            assert status == 0, stderr
            names = ["response.json", "log.mcap", "trajectory.csv"]
            names += ["arm.urdf", "arm.mjcf"] if path is arm else []
            for name in names:
                assert (remote / name).read_bytes() == (local / name).read_bytes(), name
            assert sorted(p.name for p in remote.iterdir()) == sorted(
                p.name for p in local.iterdir()
            )
            pid = json.loads((local / "response.json").read_bytes())["id"]
            assert stdout.startswith(f"{pid} duration ")
            if (remote / "figure.png").exists():  # a server with figures: the same ones
                for name in ("figure.png", "figure.svg"):
                    assert (remote / name).read_bytes() == (local / name).read_bytes()
            else:
                assert "404" in stderr and "no figure written" in stderr

        # Without --out: response.json only, in the current directory.
        cwd = tmp_path / "cwd"
        cwd.mkdir()
        monkeypatch.chdir(cwd)
        status, _, _ = run(["plan", str(chained), "--server", server.url, "-q"], capsys)
        assert status == 0
        assert [p.name for p in cwd.iterdir()] == ["response.json"]
        assert (cwd / "response.json").read_bytes() == (
            tmp_path / "local-chained" / "response.json"
        ).read_bytes()

        # The server's error body is printed as it came.
        bad = write_request(tmp_path, UNREACHABLE, "bad.json")
        status, _, stderr = run(["plan", str(bad), "--server", server.url, "-q"], capsys)
        assert status == 2
        request = urllib.request.Request(
            server.url + "/plan",
            data=bad.read_bytes(),
            headers={"Content-Type": "application/json"},
        )
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=60)
        assert stderr.encode() == refused.value.read() + b"\n"
        assert json.loads(stderr)["code"] == "motion_unreachable"


# ---------------------------------------------------------------------------- serve, script


def test_serve_answers_healthz(env: dict[str, str], tmp_path: Path) -> None:
    start = time.monotonic()
    port = free_port()
    environ = env | {"HOLOPLAN_PORT": str(port), "HOLOPLAN_LOG_LEVEL": "warning"}
    with (tmp_path / "serve.log").open("wb") as log:
        proc = subprocess.Popen(
            [str(SCRIPT), "serve"],
            env=environ,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    try:
        health: dict[str, Any] | None = None
        while health is None and time.monotonic() - start < SERVE_BOUND_S - 10:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                    health = json.loads(r.read())
            except OSError:
                assert proc.poll() is None, (tmp_path / "serve.log").read_text()
                time.sleep(0.2)
        assert health is not None and health["status"] == "ok"
        proc.send_signal(signal.SIGTERM)
        # As python -m service: uvicorn shuts down, then re-raises the signal it caught.
        status = proc.wait(timeout=max(1.0, SERVE_BOUND_S - (time.monotonic() - start)))
        assert status in (0, -signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert time.monotonic() - start < SERVE_BOUND_S


def test_console_script_and_module_exist() -> None:
    assert SCRIPT.exists(), "run .venv/bin/pip install -e . (pyproject.toml [project.scripts])"
    for command in ([str(SCRIPT), "--help"], [sys.executable, "-m", "service.cli", "--help"]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
        assert done.returncode == 0, done.stderr
        assert "plan" in done.stdout and "serve" in done.stdout


def test_stdin_dash_in_process(
    env: dict[str, str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(cli_local, "_figures", lambda *_: {})
    body = json.dumps(CHAINED).encode()
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(body)))
    status, stdout, _ = run(["plan", "-", "--out", str(tmp_path), "-q"], capsys)
    assert status == 0 and stdout.count("\n") == 1
    assert json.loads((tmp_path / "response.json").read_bytes())["system"] == "chained_form"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


# ---------------------------------------------------------------------------- a broken server

PLAN_ID = "ab" * 32


class RawServer:
    """A tiny HTTP server on a raw socket, answering each request with the bytes
    ``answer(method, path)`` gives (then, unless ``reset``, a clean close; with ``reset``
    an RST); the answers of a broken server or a proxy cutting its body short."""

    def __init__(self, answer: Any, *, reset: bool = False) -> None:
        import socket
        import threading

        self.answer = answer
        self.reset = reset
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.requests: list[tuple[str, str]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self) -> None:
        import socket
        import struct

        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            with conn:
                conn.settimeout(5)
                data = b""
                while b"\r\n\r\n" not in data:
                    chunk = conn.recv(65536)
                    if not chunk:
                        break
                    data += chunk
                head, _, body = data.partition(b"\r\n\r\n")
                lines = head.decode("latin-1").split("\r\n")
                method, path, _ = lines[0].split(" ", 2)
                length = next(
                    (int(v) for k, _, v in (h.partition(":") for h in lines[1:])
                     if k.strip().lower() == "content-length"),
                    0,
                )  # fmt: skip
                while len(body) < length:  # read it all: unread bytes would reset the close
                    body += conn.recv(65536)
                self.requests.append((method, path))
                conn.sendall(self.answer(method, path))
                if self.reset:
                    conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sock.close()


def http_answer(status: str, body: bytes, *, length: int | None = None, extra: str = "") -> bytes:
    """An HTTP/1.1 answer announcing ``length`` bytes (default: the body's)."""
    announced = len(body) if length is None else length
    head = (
        f"HTTP/1.1 {status}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {announced}\r\nConnection: close\r\n{extra}\r\n"
    )
    return head.encode() + body


PLAN_BODY = json.dumps(
    {"id": PLAN_ID, "duration": 4.0, "validation": {"passed": True},
     "log_url": f"/plans/{PLAN_ID}/log.mcap"}
).encode()  # fmt: skip

BROKEN = {
    "truncated": (lambda m, p: http_answer("200 OK", b'{"id": "ab', length=1000), False),
    "truncated_error": (
        lambda m, p: http_answer("503 Service Unavailable", b'{"code": "', length=1000),
        False,
    ),
    "chunk_cut": (
        lambda m, p: b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\na\r\n0123456789\r\n",
        False,
    ),
    "reset_mid_body": (lambda m, p: http_answer("200 OK", b'{"id": "ab', length=1000), True),
    "log_truncated": (
        lambda m, p: (
            http_answer("200 OK", PLAN_BODY)
            if m == "POST"
            else http_answer("200 OK", b"\x89MCAP0\r\n", length=5000)
        ),
        False,
    ),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_an_answer_cut_off_is_one_error_line_not_a_traceback(
    env: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    answer, reset = BROKEN[case]
    server = RawServer(answer, reset=reset)
    try:
        path = write_request(tmp_path, CHAINED)
        argv = ["plan", str(path), "--server", server.url, "--out", str(tmp_path / "out"), "-q"]
        status, stdout, stderr = run(argv, capsys)
    finally:
        server.close()
    assert status == cli.EXIT_SERVER, stderr
    assert stdout == "" and "Traceback" not in stderr
    assert len(stderr.splitlines()) == 1
    error = error_line(stderr)
    assert error["code"] == "response_incomplete" and error["argument"] is None
    assert server.url in error["detail"]
    if case in ("truncated", "log_truncated"):
        assert "1000" in error["detail"] or "5000" in error["detail"]
    assert not (tmp_path / "out" / "response.json").exists()  # nothing written of it


@pytest.mark.parametrize(
    ("body", "code"),
    [
        (http_answer("200 OK", b"not json at all"), "bad_response"),
        (http_answer("200 OK", b"[1, 2, 3]"), "bad_response"),
        (http_answer("200 OK", b'"a string"'), "bad_response"),
        (http_answer("200 OK", b""), "bad_response"),
        (b"SPEAK FRIEND\r\n\r\n", "bad_response"),
        (http_answer("500 Internal Server Error", b"<html>oops</html>"), "http_500"),
    ],
)
def test_an_answer_that_is_no_plan_is_one_error_line(
    env: dict[str, str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    body: bytes,
    code: str,
) -> None:
    server = RawServer(lambda m, p: body)
    try:
        path = write_request(tmp_path, CHAINED)
        status, _, stderr = run(["plan", str(path), "--server", server.url, "-q"], capsys)
    finally:
        server.close()
    assert status == cli.EXIT_SERVER and "Traceback" not in stderr
    assert len(stderr.splitlines()) == 1 and error_line(stderr)["code"] == code


def test_a_plan_with_odd_fields_still_gets_its_summary_line(
    env: dict[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    odd = json.dumps({"id": PLAN_ID, "duration": "long", "validation": [], "log_url": None})
    server = RawServer(lambda m, p: http_answer("200 OK", odd.encode()))
    try:
        path = write_request(tmp_path, CHAINED)
        status, stdout, _ = run(
            ["plan", str(path), "--server", server.url, "-q", "--out", str(tmp_path / "o")],
            capsys,
        )
    finally:
        server.close()
    assert status == 0
    assert stdout.startswith(f"{PLAN_ID} duration ? s, validation FAILED")


def test_a_truncated_answer_through_the_console_script(env: dict[str, str], tmp_path: Path) -> None:
    server = RawServer(BROKEN["truncated"][0])
    try:
        path = write_request(tmp_path, CHAINED)
        done = subprocess.run(
            [str(SCRIPT), "plan", str(path), "--server", server.url, "-q"],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
            check=False,
        )
    finally:
        server.close()
    assert done.returncode == cli.EXIT_SERVER
    assert done.stdout == "" and "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1
    error = json.loads(done.stderr)
    assert error["code"] == "response_incomplete"
    assert "after 10 bytes of the 1000 it announced" in error["detail"]


def test_the_summary_reports_the_closed_loop_and_the_monte_carlo() -> None:
    """With feedback and robustness the summary line says how the closed loop lands, its
    delay margin and the Monte Carlo's figures; without them, nothing more."""
    with TestClient(create_app(Settings(store_path=Path(tempfile.mkdtemp()) / "s"))) as client:
        body = {
            **CHAINED,
            "feedback": {},
            "robustness": {"samples": 4, "seed": 1, "q0": 0.01},
        }
        data = client.post("/plan", json=body).json()
    line = cli.summary(cli.Result(data["id"], data, []))
    fb = data["feedback"]
    error = data["robustness"]["closed_loop"]["final_pose_error"]
    assert f"closed loop lands {fb['closed_loop']['final_pose_error_max']:.3g}" in line
    assert f"delay margin {fb['delay_margin']:.3g} s" in line or "delay margin >=" in line
    assert f"Monte Carlo (4 samples) closed-loop miss p50 {error['p50']:.3g}" in line
    plain = cli.summary(cli.Result("x", {"duration": 1.0, "validation": {"passed": True}}, []))
    assert plain == "x duration 1 s, validation passed, wrote "
