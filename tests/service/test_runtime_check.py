"""The startup check of the uvicorn internals service/runtime relies on, and uvicorn's pin."""

from __future__ import annotations

import importlib.util
import logging
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import uvicorn
import uvicorn.config

import service.runtime.internals as internals
import service.runtime.server as server_module
from service.runtime import TESTED_UVICORN, UvicornInternalsError, check_uvicorn_internals, serve
from service.settings import Settings

ROOT = Path(__file__).parents[2]


def _release(version: str) -> tuple[int, int]:
    major, minor = version.split(".")[:2]
    return int(major), int(minor)


def test_check_passes_on_the_installed_uvicorn(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="uvicorn.error"):
        check_uvicorn_internals()
    assert not caplog.records


def test_the_pin_is_the_tested_range_and_holds_the_lock() -> None:
    dependencies = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert f"uvicorn{TESTED_UVICORN}" in dependencies
    (locked,) = re.findall(r"^uvicorn==(\S+)$", (ROOT / "requirements.lock").read_text(), re.M)
    bounds = re.fullmatch(r">=(\d+\.\d+),<(\d+\.\d+)", TESTED_UVICORN)
    assert bounds, TESTED_UVICORN
    low, high = bounds.groups()
    for version in (locked, uvicorn.__version__):
        assert _release(low) <= _release(version) < _release(high), version


def _drop_cycle_attribute(monkeypatch: pytest.MonkeyPatch) -> None:
    init = internals.RequestResponseCycle.__init__

    def without_disconnected(self: Any, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        del self.disconnected

    monkeypatch.setattr(internals.RequestResponseCycle, "__init__", without_disconnected)


def _cycle_keeps_receiving(monkeypatch: pytest.MonkeyPatch) -> None:
    async def receive(self: Any) -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    monkeypatch.setattr(internals.RequestResponseCycle, "receive", receive)


def _parse_errors_bypass_the_400(monkeypatch: pytest.MonkeyPatch) -> None:
    def data_received(self: Any, data: bytes) -> None:
        self.parser.feed_data(data)

    monkeypatch.setattr(internals.HttpToolsProtocol, "data_received", data_received)


def _no_server_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    def init(self: Any, config: Any, sockets: Any) -> None:
        self.config = config

    monkeypatch.setattr(internals.Process, "__init__", init)


@pytest.mark.parametrize(
    ("break_it", "named"),
    [
        (
            lambda m: m.delattr(internals.HttpToolsProtocol, "on_message_begin"),
            "uvicorn.protocols.http.httptools_impl.HttpToolsProtocol.on_message_begin: "
            "no such method",
        ),
        (
            lambda m: m.delattr(internals.HttpToolsProtocol, "send_400_response"),
            "uvicorn.protocols.http.httptools_impl.HttpToolsProtocol.send_400_response: "
            "no such method",
        ),
        (
            _parse_errors_bypass_the_400,
            "HttpToolsProtocol.data_received: no longer uses 'send_400_response'",
        ),
        (
            _drop_cycle_attribute,
            "uvicorn.protocols.http.httptools_impl.RequestResponseCycle().disconnected: "
            "no such attribute",
        ),
        (
            _cycle_keeps_receiving,
            "RequestResponseCycle.receive: not http.disconnect at once when disconnected",
        ),
        (
            lambda m: m.delattr(internals.Process, "server"),
            "uvicorn.supervisors.multiprocess.Process.server: not a property",
        ),
        (_no_server_cache, "Process.__init__: no longer uses '_server'"),
        (
            lambda m: m.setattr(internals, "STARTUP_FAILURE", None),
            "uvicorn.config.STARTUP_FAILURE: None, not an int",
        ),
    ],
)
def test_check_names_a_missing_internal(
    monkeypatch: pytest.MonkeyPatch,
    break_it: Callable[[pytest.MonkeyPatch], None],
    named: str,
) -> None:
    break_it(monkeypatch)
    with pytest.raises(UvicornInternalsError) as raised:
        check_uvicorn_internals()
    message = str(raised.value)
    assert named in message
    assert f"uvicorn {uvicorn.__version__} is installed" in message
    assert f"uvicorn{TESTED_UVICORN}" in message


def test_a_missing_name_fails_at_import(monkeypatch: pytest.MonkeyPatch) -> None:
    """Before any check can run: internals.py, executed afresh without uvicorn's name."""
    monkeypatch.delattr(uvicorn.config, "STARTUP_FAILURE")
    spec = importlib.util.spec_from_file_location("_internals_afresh", internals.__file__)
    assert spec and spec.loader
    with pytest.raises(RuntimeError) as raised:
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
    message = str(raised.value)
    assert type(raised.value).__name__ == "UvicornInternalsError"
    assert "cannot import name 'STARTUP_FAILURE' from 'uvicorn.config'" in message
    assert f"uvicorn {uvicorn.__version__} is installed" in message
    assert f"uvicorn{TESTED_UVICORN}" in message


def test_an_untested_version_that_passes_is_warned_about(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(uvicorn, "__version__", "0.99.0")
    with caplog.at_level(logging.WARNING, logger="uvicorn.error"):
        check_uvicorn_internals()
    assert f"uvicorn 0.99.0 is outside the tested uvicorn{TESTED_UVICORN}" in caplog.text


def test_serve_checks_before_it_starts(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    def not_started(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a server was built before the check")

    monkeypatch.setattr(server_module, "BoundedServer", not_started)
    monkeypatch.setattr(server_module, "Supervisor", not_started)
    monkeypatch.delattr(internals.HttpToolsProtocol, "on_message_begin")
    for workers in (1, 2):
        with pytest.raises(UvicornInternalsError, match="on_message_begin"):
            serve(Settings(store_path=tmp_path, workers=workers))
