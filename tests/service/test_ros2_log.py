"""The ROS 2 channels of an arm plan's MCAP log, read back with ``mcap_ros2.reader`` (the
issue's reader), decoded again with rosbags' own CDR decoder and ROS 2 Humble's official
message definitions (independent of mcap-ros2-support), and compared with the response,
the URDF export and the encoder's bytes message by message."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_typestore

from planner import Arm, ArmProblem, ArmSolution, Holonomy, TaskPose, solve
from service.artefacts import ros2
from service.artefacts.ros2_schemas import (
    JOINT_STATE,
    JOINT_TRAJECTORY,
    STRING,
    TF_MESSAGE,
    schema_text,
)

from .conftest import NODE_MODULES, SECTION4, make_client, mcap_doctor, pymcap_cli, run_node

TOPICS = {
    "/joint_states": (JOINT_STATE, "per sample"),
    "/tf": (TF_MESSAGE, "per sample"),
    "/robot_description": (STRING, "once"),
    "/tf_static": (TF_MESSAGE, "once"),
    "/joint_trajectory": (JOINT_TRAJECTORY, "once"),
}
JOINTS = ["joint1", "joint2", "joint3"]
HUMBLE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[TestClient, dict[str, Any], bytes]:
    client = make_client(tmp_path_factory.mktemp("ros2") / "store")
    response = client.post("/plan", json=SECTION4)
    assert response.status_code == 200, response.text[:300]
    body = response.json()
    log = client.get(body["log_url"]).content
    return client, body, log


def messages(log: bytes) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for message in read_ros2_messages(io.BytesIO(log), topics=list(TOPICS)):
        out.setdefault(message.channel.topic, []).append(message)
    return out


def test_every_ros2_channel_reads_back_with_mcap_ros2(run: tuple[Any, Any, bytes]) -> None:
    _, body, log = run
    n = len(body["trajectory"]["t"])
    read = messages(log)
    assert set(read) == set(TOPICS)
    for topic, (name, when) in TOPICS.items():
        assert len(read[topic]) == (n if when == "per sample" else 1), topic
        first = read[topic][0]
        assert first.schema.name == name and first.schema.encoding == "ros2msg"
        assert first.channel.message_encoding == "cdr"
        assert first.schema.data == schema_text(name)
    summary = make_reader(io.BytesIO(log)).get_summary()
    assert summary is not None
    latched = {
        channel.topic
        for channel in summary.channels.values()
        if "durability: 1" in channel.metadata.get("offered_qos_profiles", "")
    }
    assert latched == {"/tf_static", "/robot_description"}


def test_joint_states_are_the_responses_samples(run: tuple[Any, Any, bytes]) -> None:
    _, body, log = run
    traj = body["trajectory"]
    states = messages(log)["/joint_states"]
    t_ns = [round(t * 1e9) for t in traj["t"]]
    assert [m.log_time_ns for m in states] == t_ns
    stamps = [m.ros_msg.header.stamp for m in states]
    assert [s.sec * 10**9 + s.nanosec for s in stamps] == t_ns
    assert all(list(m.ros_msg.name) == JOINTS for m in states)
    np.testing.assert_array_equal([m.ros_msg.position for m in states], traj["q"])
    np.testing.assert_array_equal([m.ros_msg.velocity for m in states], traj["q_dot"])
    effort = np.array([m.ros_msg.effort for m in states])
    np.testing.assert_array_equal(effort[:, :2], traj["tau"])
    assert not effort[:, 2].any()  # the passive joint has no drive torque


def _yaw(rotation: Any) -> float:
    assert rotation.x == 0.0 and rotation.y == 0.0
    return 2.0 * math.atan2(rotation.z, rotation.w)


def test_tf_chain_puts_the_tool_at_the_planned_task_point(run: tuple[Any, Any, bytes]) -> None:
    """base -> link1 -> link2 -> link3 (/tf) -> tool (/tf_static), composed, is the task
    point (x, y) of every sample and link 3's angle is q1 + q2 + q3."""
    _, body, log = run
    read = messages(log)
    (static,) = read["/tf_static"]
    fixed = {(tf.header.frame_id, tf.child_frame_id): tf for tf in static.ros_msg.transforms}
    assert set(fixed) == {("world", "base"), ("link3", "tool")}
    tool = fixed["link3", "tool"].transform.translation
    assert tool.x == body["arm"]["percussion"] and tool.y == 0.0
    for k, message in enumerate(read["/tf"]):
        frames = [(tf.header.frame_id, tf.child_frame_id) for tf in message.ros_msg.transforms]
        assert frames == [("base", "link1"), ("link1", "link2"), ("link2", "link3")]
        x = y = angle = 0.0
        for tf in message.ros_msg.transforms:
            step = tf.transform.translation
            x += math.cos(angle) * step.x - math.sin(angle) * step.y
            y += math.sin(angle) * step.x + math.cos(angle) * step.y
            angle += _yaw(tf.transform.rotation)
        x += math.cos(angle) * tool.x
        y += math.sin(angle) * tool.x
        chi = body["trajectory"]["chi"][k]
        assert (x, y) == pytest.approx(chi[:2], abs=1e-12)
        q = body["trajectory"]["q"][k]
        assert math.remainder(angle - sum(q), 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_robot_description_is_the_urdf_export(run: tuple[TestClient, Any, bytes]) -> None:
    client, body, log = run
    (description,) = messages(log)["/robot_description"]
    urdf = client.get(f"/plans/{body['id']}/arm.urdf").text
    assert description.ros_msg.data == urdf
    assert description.log_time_ns == 0


def test_joint_trajectory_is_the_whole_plan(run: tuple[Any, Any, bytes]) -> None:
    _, body, log = run
    traj = body["trajectory"]
    (message,) = messages(log)["/joint_trajectory"]
    trajectory = message.ros_msg
    assert list(trajectory.joint_names) == JOINTS
    points = trajectory.points
    assert len(points) == len(traj["t"])
    np.testing.assert_array_equal([p.positions for p in points], traj["q"])
    np.testing.assert_array_equal([p.velocities for p in points], traj["q_dot"])
    np.testing.assert_array_equal([list(p.effort)[:2] for p in points], traj["tau"])
    times = [p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in points]
    assert times == [round(t * 1e9) for t in traj["t"]]
    # accelerations: the planner's own (the response has none), for the same problem
    solution = solve(
        ArmProblem(
            start=TaskPose(0, 0, 0),
            goal=TaskPose(1, 1, 0),
            duration=3.0,
            holonomy=Holonomy(form="48", sign="upper"),
            sample_rate=SECTION4["sample_rate"],
        )
    )
    assert isinstance(solution, ArmSolution)
    np.testing.assert_array_equal([p.positions for p in points], solution.trajectory.q)
    np.testing.assert_array_equal([p.accelerations for p in points], solution.trajectory.q_ddot)


def test_humble_definitions_decode_every_message_the_same(run: tuple[Any, Any, bytes]) -> None:
    """rosbags' CDR decoder with ROS 2 Humble's own definitions reads every message as
    mcap_ros2 (with our schemas) does: our schemas are the official types' fields."""
    _, _, log = run
    reader = make_reader(io.BytesIO(log))
    decoded = {topic: [m.ros_msg for m in found] for topic, found in messages(log).items()}
    counts: dict[str, int] = {}
    for schema, channel, message in reader.iter_messages(topics=list(TOPICS)):
        k = counts.setdefault(channel.topic, 0)
        counts[channel.topic] += 1
        theirs = HUMBLE.deserialize_cdr(message.data, schema.name)
        ours = decoded[channel.topic][k]
        if schema.name == JOINT_STATE:
            assert list(theirs.name) == list(ours.name)
            np.testing.assert_array_equal(theirs.position, ours.position)
            np.testing.assert_array_equal(theirs.effort, ours.effort)
            assert theirs.header.stamp.nanosec == ours.header.stamp.nanosec
        elif schema.name == TF_MESSAGE:
            for a, b in zip(theirs.transforms, ours.transforms, strict=True):
                assert a.child_frame_id == b.child_frame_id
                assert a.transform.rotation.z == b.transform.rotation.z
                assert a.transform.translation.x == b.transform.translation.x
        elif schema.name == STRING:
            assert theirs.data == ours.data
        else:
            assert len(theirs.points) == len(ours.points)
            np.testing.assert_array_equal(
                theirs.points[-1].accelerations, ours.points[-1].accelerations
            )
        # re-encoded by rosbags from its own reading: the same bytes
        assert HUMBLE.serialize_cdr(theirs, schema.name) == message.data
    assert counts.keys() == TOPICS.keys()


def _reference(type_name: str, **fields: Any) -> bytes:
    return ros2.encoder(type_name)(fields)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    horizon=st.floats(1e-3, 3000.0),
)
def test_messages_are_the_encoders_byte_for_byte(n: int, seed: int, horizon: float) -> None:
    """The numpy-made messages of every channel, message by message, are what
    mcap-ros2-support's encoder makes of the same values."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, horizon, n))
    q, q_dot, q_ddot = (rng.normal(scale=10.0, size=(n, 3)) for _ in range(3))
    tau = rng.normal(scale=100.0, size=(n, 3))
    arm = Arm(base=(float(rng.normal()), float(rng.normal())))
    per_sample, once = ros2.arm_channels(arm, t, q, q_dot, q_ddot, tau)
    joint_states, tf = (channel.rows(0, n) for channel in per_sample)
    ns = np.rint(t * 1e9).astype(np.int64)
    stamps = [{"sec": int(v // 10**9), "nanosec": int(v % 10**9)} for v in ns]
    effort = [[float(a), float(b), 0.0] for a, b in tau[:, :2]]
    for i in range(n):
        header = {"stamp": stamps[i], "frame_id": ""}
        assert joint_states[i].tobytes() == _reference(
            JOINT_STATE,
            header=header,
            name=JOINTS,
            position=list(q[i]),
            velocity=list(q_dot[i]),
            effort=effort[i],
        )
        origins = [arm.base, (arm.links[0].length, 0.0), (arm.links[1].length, 0.0)]
        frames = [("base", "link1"), ("link1", "link2"), ("link2", "link3")]
        transforms = [
            {
                "header": {"stamp": stamps[i], "frame_id": parent},
                "child_frame_id": child,
                "transform": {
                    "translation": {"x": ox, "y": oy, "z": 0.0},
                    "rotation": {
                        "x": 0.0,
                        "y": 0.0,
                        "z": math.sin(q[i, j] / 2),
                        "w": math.cos(q[i, j] / 2),
                    },
                },
            }
            for j, ((parent, child), (ox, oy)) in enumerate(zip(frames, origins, strict=True))
        ]
        assert tf[i].tobytes() == _reference(TF_MESSAGE, transforms=transforms)
    points = [
        {
            "positions": list(q[i]),
            "velocities": list(q_dot[i]),
            "accelerations": list(q_ddot[i]),
            "effort": effort[i],
            "time_from_start": stamps[i],
        }
        for i in range(n)
    ]
    trajectory = once[2]
    assert trajectory.template == _reference(
        JOINT_TRAJECTORY,
        header={"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        joint_names=JOINTS,
        points=points,
    )


def test_stamps_beyond_int32_seconds_are_refused() -> None:
    t = np.array([0.0, 2.0**31])
    zeros = np.zeros((2, 3))
    with pytest.raises(ValueError, match="int32"):
        ros2.arm_channels(Arm(), t, zeros, zeros, zeros, zeros)


def test_pymcap_cli_doctor_accepts_the_log_with_ros2_channels(
    run: tuple[Any, Any, bytes], tmp_path: Path
) -> None:
    tool = pymcap_cli()
    if tool is None:
        pytest.skip("pymcap-cli is not installed (it is in the test extra)")
    path = tmp_path / "plan.mcap"
    path.write_bytes(run[2])
    report = mcap_doctor(tool, path)
    assert report["returncode"] == 0, report["findings"]
    assert report["summary"]["errors"] == 0 and report["summary"]["warnings"] == 0


def test_log_with_ros2_channels_is_what_the_mcap_writer_writes(
    run: tuple[Any, Any, bytes], monkeypatch: pytest.MonkeyPatch
) -> None:
    from .test_mcap_log import rewritten_by_mcap

    log = run[2]
    assert rewritten_by_mcap(log, monkeypatch) == log


def test_the_readmes_ros2_example_reads_the_log(
    run: tuple[Any, Any, bytes], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The README's Python example, run as written on a plan's log."""
    readme = (Path(__file__).parents[2] / "README.md").read_text()
    blocks = [b.split("```")[0] for b in readme.split("```python\n")[1:]]
    (source,) = [b for b in blocks if "read_ros2_messages" in b]
    (tmp_path / "log.mcap").write_bytes(run[2])
    monkeypatch.chdir(tmp_path)
    scope: dict[str, Any] = {}
    exec(compile(source, "README.md", "exec"), scope)
    assert scope["m"].log_time_ns == round(run[1]["trajectory"]["t"][-1] * 1e9)
    assert list(scope["m"].ros_msg.position) == run[1]["trajectory"]["q"][-1]


FOXGLOVE_DECODE = r"""
const fs = require("node:fs");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

async function main() {
  const bytes = fs.readFileSync(process.argv[2]);
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
  const reader = await McapIndexedReader.Initialize({
    readable, decompressHandlers: await loadDecompressHandlers() });
  const readers = new Map();
  const out = {};
  for (const channel of reader.channelsById.values()) {
    if (channel.messageEncoding !== "cdr") continue;
    const schema = reader.schemasById.get(channel.schemaId);
    const text = new TextDecoder().decode(schema.data);
    readers.set(channel.id, new MessageReader(parse(text, { ros2: true })));
    out[channel.topic] = { schema: schema.name, messages: [] };
  }
  for await (const message of reader.readMessages()) {
    if (!readers.has(message.channelId)) continue;
    const decoded = readers.get(message.channelId).readMessage(message.data);
    out[reader.channelsById.get(message.channelId).topic].messages.push(decoded);
  }
  process.stdout.write(JSON.stringify(out, (k, v) =>
    ArrayBuffer.isView(v) ? Array.from(v) : typeof v === "bigint" ? String(v) : v));
}
main().catch((error) => { process.stderr.write(String(error.stack ?? error)); process.exit(1); });
"""


def test_foxgloves_own_decoder_reads_every_ros2_message(
    run: tuple[Any, Any, bytes], tmp_path: Path
) -> None:
    """@foxglove/rosmsg (schema parser) and @foxglove/rosmsg2-serialization (CDR reader),
    the libraries Foxglove decodes ROS 2 channels with, over @mcap/core's indexed reader
    (npm, tests/clients/ts): every message, the same values as the response."""
    node = shutil.which("node")
    if node is None or not (NODE_MODULES / "@foxglove" / "rosmsg2-serialization").is_dir():
        pytest.skip("node or the npm packages of tests/clients/ts (npm ci there) are missing")
    _, body, log = run
    done = run_node(node, FOXGLOVE_DECODE, log, tmp_path)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert {topic: entry["schema"] for topic, entry in seen.items()} == {
        topic: name for topic, (name, _) in TOPICS.items()
    }
    traj = body["trajectory"]
    states = seen["/joint_states"]["messages"]
    assert [m["position"] for m in states] == traj["q"]
    assert [m["effort"][:2] for m in states] == traj["tau"]
    assert [m["header"]["stamp"]["nanosec"] for m in states][:2] == [0, round(traj["t"][1] * 1e9)]
    (description,) = seen["/robot_description"]["messages"]
    assert description["data"].startswith("<?xml") and 'name="joint3"' in description["data"]
    (trajectory,) = seen["/joint_trajectory"]["messages"]
    assert [p["velocities"] for p in trajectory["points"]] == traj["q_dot"]
    frames = [tf["child_frame_id"] for tf in seen["/tf"]["messages"][-1]["transforms"]]
    assert frames == ["link1", "link2", "link3"]
