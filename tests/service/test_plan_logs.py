"""The MCAP log of a real plan: every channel, every sample, matching the response."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from .conftest import CHAINED, mcap_doctor, pymcap_cli

ARM_TOPICS = {"/inputs", "/chained_state", "/task_state", "/joints", "/torques", "/scene"}
"""The arm's JSON channels (its ROS 2 channels: tests/service/test_ros2_log.py)."""


def read_log(data: bytes):
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    messages: dict[str, list[dict]] = {}
    times: dict[str, list[int]] = {}
    for schema, channel, message in reader.iter_messages():
        if channel.message_encoding == "cdr":
            assert schema.encoding == "ros2msg"
            continue
        messages.setdefault(channel.topic, []).append(json.loads(message.data))
        times.setdefault(channel.topic, []).append(message.log_time)
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
    metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    attachments = {a.name: a for a in reader.iter_attachments()}
    return summary, messages, times, metadata, attachments


def test_arm_log_has_every_channel_and_matches_the_response(arm_run) -> None:
    client, response = arm_run
    body = response.json()
    log = client.get(body["log_url"]).content
    summary, messages, times, metadata, attachments = read_log(log)
    n = len(body["trajectory"]["t"])
    assert set(messages) == ARM_TOPICS
    assert all(len(m) == n for m in messages.values())
    t_ns = [round(t * 1e9) for t in body["trajectory"]["t"]]
    assert times["/joints"] == t_ns
    q = np.array([[m["q1"], m["q2"], m["q3"]] for m in messages["/joints"]])
    np.testing.assert_array_equal(q, np.array(body["trajectory"]["q"]))
    tau = np.array([[m["tau1"], m["tau2"]] for m in messages["/torques"]])
    np.testing.assert_array_equal(tau, np.array(body["trajectory"]["tau"]))
    assert max(abs(m["tau3_residual"]) for m in messages["/torques"]) < 1e-10
    scene = messages["/scene"][0]
    (entity,) = scene["entities"]
    assert entity["frame_id"] == "world" and len(entity["lines"][0]["points"]) == 5
    assert metadata["plan"]["id"] == body["id"] and metadata["plan"]["system"] == "manipulator"
    request = json.loads(attachments["request.json"].data)
    assert request["system"] == "manipulator" and request["holonomy"]["form"] == "48"
    assert summary.statistics.message_count == n * (len(ARM_TOPICS) + 2) + 3


def test_chained_log_and_independent_reader(client, tmp_path: Path) -> None:
    body = client.post("/plan", json=CHAINED).json()
    log = client.get(body["log_url"]).content
    _, messages, _, metadata, _ = read_log(log)
    assert set(messages) == {"/inputs", "/chained_state"}
    xi = np.array([[m["xi1"], m["xi2"], m["xi3"]] for m in messages["/chained_state"]])
    np.testing.assert_array_equal(xi, np.array(body["trajectory"]["xi"]))
    assert metadata["plan"]["validation_passed"] == "true"
    tool = pymcap_cli()
    if tool is None:
        pytest.skip("pymcap-cli is not installed (it is in the test extra)")
    path = tmp_path / "plan.mcap"
    path.write_bytes(log)
    report = mcap_doctor(tool, path)
    assert report["returncode"] == 0, report["findings"]
    assert report["summary"]["errors"] == 0 and report["summary"]["warnings"] == 0
