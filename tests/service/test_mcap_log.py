"""MCAP plan logs: read back with mcap's reader, a strict schema check, and independent
readers (``pymcap-cli doctor``; the TypeScript ``@mcap/core`` reader when node has it)."""

from __future__ import annotations

import importlib.resources
import io
import json
import math
import os
import shutil
import subprocess
import tracemalloc
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mcap.writer
import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from planner.core.deadline import Deadline
from planner.errors import CancelledError
from service.artefacts import CHUNK_SIZE, COMPRESSION_LEVEL, mcap_writer, write_plan_log

from .conftest import NODE_MODULES, mcap_doctor, pymcap_cli, run_node

N = 57
K = 4
TOPIC_FIELDS = {
    "/inputs": ("u1", "u2"),
    "/chained_state": ("xi1", "xi2", "xi3", "dxi1", "dxi2", "dxi3"),
    "/task_state": ("x", "y", "theta"),
    "/joints": ("q1", "q2", "q3"),
    "/torques": ("tau1", "tau2", "tau3"),
}
SCHEMA_NAMES = {
    "/inputs": "holoplan.Inputs",
    "/chained_state": "holoplan.ChainedState",
    "/task_state": "holoplan.TaskState",
    "/joints": "holoplan.Joints",
    "/torques": "holoplan.Torques",
}
AWKWARD_FLOATS = [
    0.0,
    -0.0,
    5e-324,
    -2.2250738585072014e-308,
    1.7976931348623157e308,
    0.1,
    1 / 3,
    2.0**53 + 2.0,
    1e16,
    -1e-7,
    123456789.12345679,
]
REQUEST = {"start": [0.0, 0.1, -0.2], "goal": [1.0, 2.0, 0.5], "duration": 3.0, "form": "a"}
METADATA = {"status": "ok", "duration_s": "3.0", "form": "a", "alpha": "first"}
SCENE_SCHEMA = json.loads(
    (
        importlib.resources.files("service.artefacts") / "foxglove_schemas" / "SceneUpdate.json"
    ).read_text()
)


def make_inputs(n: int = N, seed: int = 0) -> dict[str, Any]:
    """Times with awkward spacing, values that stress float printing, an arm."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(1e-4, 0.1, n - 1)]))
    series = {
        topic: {field: rng.standard_normal(n) * 10.0 ** rng.integers(-12, 12) for field in fields}
        for topic, fields in TOPIC_FIELDS.items()
    }
    series["/joints"]["q1"][: len(AWKWARD_FLOATS)] = AWKWARD_FLOATS[:n]
    arm = rng.uniform(-2.0, 2.0, size=(n, K, 2))
    arm[:, 0, :] = 0.0
    return {"request": REQUEST, "metadata": METADATA, "t": t, "series": series, "arm_points": arm}


@pytest.fixture(scope="module")
def inputs() -> dict[str, Any]:
    return make_inputs()


@pytest.fixture(scope="module")
def log(inputs: dict[str, Any]) -> bytes:
    return write_plan_log(**inputs)


def expected_ns(t: np.ndarray) -> list[int]:
    return [round(x * 1e9) for x in t.tolist()]


def messages_by_topic(data: bytes) -> dict[str, list[tuple[Message, Any]]]:
    out: dict[str, list[tuple[Message, Any]]] = {}
    for _, channel, message in make_reader(io.BytesIO(data)).iter_messages():
        out.setdefault(channel.topic, []).append((message, json.loads(message.data)))
    for records in out.values():
        records.sort(key=lambda record: record[0].sequence)
    return out


# A strict validator for the JSON-schema subset the Foxglove schemas use; it also
# rejects properties the schema does not list (the official schemas allow them, but we
# have no reason to send any).
def schema_errors(value: Any, schema: Mapping[str, Any], path: str = "$") -> list[str]:
    if "oneOf" in schema:
        matches = [s for s in schema["oneOf"] if not schema_errors(value, s, path)]
        return [] if len(matches) == 1 else [f"{path}: {value!r} matches {len(matches)} of oneOf"]
    errors: list[str] = []
    if "const" in schema and not (value == schema["const"] and type(value) is int):
        errors.append(f"{path}: {value!r} != const {schema['const']!r}")
    kind = schema.get("type")
    checks = {
        "object": lambda v: isinstance(v, dict),
        "array": lambda v: isinstance(v, list),
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    }
    if kind is not None and not checks[kind](value):
        return [*errors, f"{path}: {value!r} is not {kind}"]
    if kind in ("integer", "number"):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{path}: {value} < {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{path}: {value} > {schema['maximum']}")
    if kind == "object":
        properties = schema.get("properties", {})
        errors += [
            f"{path}: missing {key!r}" for key in schema.get("required", []) if key not in value
        ]
        errors += [f"{path}: unexpected {key!r}" for key in value if key not in properties]
        for key, item in value.items():
            if key in properties:
                errors += schema_errors(item, properties[key], f"{path}.{key}")
    if kind == "array" and "items" in schema:
        for i, item in enumerate(value):
            errors += schema_errors(item, schema["items"], f"{path}[{i}]")
    return errors


# --- structure ------------------------------------------------------------------------


def test_summary_lists_every_channel_with_its_schema(log: bytes) -> None:
    reader = make_reader(io.BytesIO(log))
    summary = reader.get_summary()
    assert summary is not None
    topics = {channel.topic: channel for channel in summary.channels.values()}
    assert list(topics) == [*TOPIC_FIELDS, "/scene"]
    for topic, channel in topics.items():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert schema.name == SCHEMA_NAMES.get(topic, "foxglove.SceneUpdate")
        assert json.loads(schema.data)["type"] == "object"
    assert summary.statistics is not None
    assert summary.statistics.message_count == N * (len(TOPIC_FIELDS) + 1)
    assert set(summary.statistics.channel_message_counts.values()) == {N}
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    header = reader.get_header()
    assert (header.library, header.profile) == ("holoplan", "")


@pytest.mark.parametrize("topic", list(TOPIC_FIELDS))
def test_series_schema_is_flat_and_typed(log: bytes, topic: str) -> None:
    summary = make_reader(io.BytesIO(log)).get_summary()
    assert summary is not None
    (channel,) = [c for c in summary.channels.values() if c.topic == topic]
    schema = json.loads(summary.schemas[channel.schema_id].data)
    properties = schema["properties"]
    assert list(properties) == ["timestamp", *TOPIC_FIELDS[topic]]
    assert schema["required"] == list(properties)
    assert all(properties[f] == {"type": "number"} for f in TOPIC_FIELDS[topic])
    stamp = properties["timestamp"]
    assert stamp["type"] == "object"
    assert {k: v["type"] for k, v in stamp["properties"].items()} == {
        "sec": "integer",
        "nsec": "integer",
    }
    text = json.dumps(schema)
    for forbidden in ("$ref", "$defs", '"null"', '"array"'):
        assert forbidden not in text


def test_file_is_chunked_in_log_time_order_with_valid_crcs(inputs: dict[str, Any]) -> None:
    data = write_plan_log(**inputs)
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records)
    assert not any(isinstance(r, Message) for r in records)  # every message is in a chunk
    assert any(isinstance(r, Chunk) for r in records)
    (data_end,) = [r for r in records if isinstance(r, DataEnd)]
    assert data_end.data_section_crc != 0  # the reader above checked it
    inner = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
    log_times = [r.log_time for r in inner if isinstance(r, Message)]
    assert len(log_times) == N * (len(TOPIC_FIELDS) + 1)
    assert log_times == sorted(log_times)


# --- contents -------------------------------------------------------------------------


def test_series_values_and_timestamps_round_trip_exactly(
    log: bytes, inputs: dict[str, Any]
) -> None:
    by_topic = messages_by_topic(log)
    ns = expected_ns(inputs["t"])
    for topic, fields in inputs["series"].items():
        records = by_topic[topic]
        assert len(records) == N
        assert [m.sequence for m, _ in records] == list(range(N))
        assert [m.log_time for m, _ in records] == ns
        assert [m.publish_time for m, _ in records] == ns
        stamps = [d["timestamp"] for _, d in records]
        assert [s["sec"] * 1_000_000_000 + s["nsec"] for s in stamps] == ns
        assert all(0 <= s["nsec"] < 1_000_000_000 for s in stamps)
        for field, values in fields.items():
            decoded = [d[field] for _, d in records]
            assert all(type(v) is float for v in decoded)
            assert [v.hex() for v in decoded] == [v.hex() for v in values.tolist()]
        for message, decoded in records:
            assert list(decoded) == ["timestamp", *fields]
            assert message.data == json.dumps(decoded, separators=(",", ":")).encode()


def test_awkward_floats_survive(log: bytes) -> None:
    decoded = [d["q1"] for _, d in messages_by_topic(log)["/joints"]]
    assert [math.copysign(1.0, v) for v in decoded[:2]] == [1.0, -1.0]
    assert decoded[: len(AWKWARD_FLOATS)] == AWKWARD_FLOATS


def test_scene_messages_draw_the_arm_and_validate(log: bytes, inputs: dict[str, Any]) -> None:
    records = messages_by_topic(log)["/scene"]
    assert len(records) == N
    assert [m.log_time for m, _ in records] == expected_ns(inputs["t"])
    for i, (message, scene) in enumerate(records):
        assert schema_errors(scene, SCENE_SCHEMA) == []
        assert scene["deletions"] == []
        (entity,) = scene["entities"]
        assert (entity["frame_id"], entity["id"]) == ("world", "arm")
        assert entity["timestamp"]["sec"] * 10**9 + entity["timestamp"]["nsec"] == message.log_time
        for key in ("metadata", "arrows", "cubes", "cylinders", "triangles", "texts", "models"):
            assert entity[key] == []
        expected = [[x, y, 0.0] for x, y in inputs["arm_points"][i].tolist()]
        (line,) = entity["lines"]
        assert line["type"] == 0  # LINE_STRIP
        assert [[p["x"], p["y"], p["z"]] for p in line["points"]] == expected
        positions = [s["pose"]["position"] for s in entity["spheres"]]
        assert [[p["x"], p["y"], p["z"]] for p in positions] == expected


def test_scene_schema_is_the_vendored_official_one(log: bytes) -> None:
    folder = importlib.resources.files("service.artefacts") / "foxglove_schemas"
    summary = make_reader(io.BytesIO(log)).get_summary()
    assert summary is not None
    (schema,) = [s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate"]
    assert schema.data == (folder / "SceneUpdate.json").read_bytes()
    assert SCENE_SCHEMA["title"] == "foxglove.SceneUpdate"
    licence = (folder / "LICENSE").read_text()
    assert "MIT License" in licence and "Foxglove" in licence


def test_schema_check_catches_a_broken_scene(log: bytes) -> None:
    scene = messages_by_topic(log)["/scene"][0][1]
    del scene["entities"][0]["cubes"]
    scene["entities"][0]["lines"][0]["type"] = 7
    scene["entities"][0]["spheres"][0]["size"]["x"] = "big"
    errors = schema_errors(scene, SCENE_SCHEMA)
    assert len(errors) == 3, errors


@pytest.mark.parametrize("topic", list(TOPIC_FIELDS))
def test_series_messages_validate_against_their_schema(log: bytes, topic: str) -> None:
    reader = make_reader(io.BytesIO(log))
    for schema, _, message in reader.iter_messages(topics=[topic]):
        assert schema is not None
        assert schema_errors(json.loads(message.data), json.loads(schema.data)) == []


def test_metadata_and_request_attachment(log: bytes) -> None:
    reader = make_reader(io.BytesIO(log))
    (metadata,) = list(reader.iter_metadata())
    assert metadata.name == "plan"
    assert metadata.metadata == METADATA
    assert list(metadata.metadata) == sorted(METADATA)
    (attachment,) = list(reader.iter_attachments())
    assert (attachment.name, attachment.media_type) == ("request.json", "application/json")
    assert (attachment.log_time, attachment.create_time) == (0, 0)
    assert attachment.data == json.dumps(REQUEST, sort_keys=True, separators=(",", ":")).encode()
    assert json.loads(attachment.data) == REQUEST


def test_without_arm_points_there_is_no_scene(inputs: dict[str, Any]) -> None:
    data = write_plan_log(**{**inputs, "arm_points": None})
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    assert [c.topic for c in summary.channels.values()] == list(TOPIC_FIELDS)


@settings(max_examples=25, deadline=None)
@given(
    values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20),
    dt=st.floats(min_value=0.0, max_value=10.0),
)
def test_any_finite_floats_round_trip(values: list[float], dt: float) -> None:
    n = len(values)
    t = np.arange(n) * dt
    arm = np.repeat(np.asarray(values)[:, None, None], 2, axis=2)
    data = write_plan_log(
        request={}, metadata={}, t=t, series={"/x": {"v": np.asarray(values)}}, arm_points=arm
    )
    by_topic = messages_by_topic(data)
    assert [d["v"] for _, d in by_topic["/x"]] == values
    assert [m.log_time for m, _ in by_topic["/x"]] == expected_ns(t)
    lines = [d["entities"][0]["lines"][0]["points"][0]["x"] for _, d in by_topic["/scene"]]
    assert lines == values


# --- the container is mcap's own ---------------------------------------------------------


def rewritten_by_mcap(data: bytes, monkeypatch: pytest.MonkeyPatch) -> bytes:
    """The records of ``data`` replayed, in file order, through ``mcap.writer.Writer``
    (the writer this module used to call), with chunks at our zstd level."""

    def compress(chunk: bytes) -> bytes:
        return zstandard.ZstdCompressor(level=COMPRESSION_LEVEL).compress(chunk)

    monkeypatch.setattr(mcap.writer, "zstandard", type("Zstd", (), {"compress": compress}))
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=CHUNK_SIZE, enable_crcs=True, enable_data_crcs=True)
    for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        if isinstance(record, Header):
            writer.start(profile=record.profile, library=record.library)
        elif isinstance(record, Attachment):
            writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, record.metadata)
        elif isinstance(record, Schema):
            assert writer.register_schema(record.name, record.encoding, record.data) == record.id
        elif isinstance(record, Channel):
            channel_id = writer.register_channel(
                record.topic, record.message_encoding, record.schema_id, record.metadata
            )
            assert channel_id == record.id
        elif isinstance(record, Message):
            writer.add_message(
                record.channel_id,
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
        elif isinstance(record, DataEnd):
            break
    writer.finish()
    return stream.getvalue()


@pytest.mark.parametrize("n", [1, N, 3001], ids=["one sample", "one chunk", "several chunks"])
def test_file_is_byte_for_byte_what_the_mcap_writer_writes(
    n: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = write_plan_log(**make_inputs(n=n, seed=n))
    per_chunk: list[int] = []  # messages in each chunk, from the message indexes after it
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(record, Chunk):
            per_chunk.append(0)
        elif isinstance(record, MessageIndex):
            per_chunk[-1] += len(record.records)
    assert sum(per_chunk) == n * (len(TOPIC_FIELDS) + 1)
    if n > N:  # several chunks, cut inside a sample too
        assert len(per_chunk) > 2
        assert any(count % (len(TOPIC_FIELDS) + 1) for count in per_chunk)
    assert rewritten_by_mcap(data, monkeypatch) == data


# --- determinism ----------------------------------------------------------------------


def test_same_inputs_give_identical_bytes(log: bytes) -> None:
    again = make_inputs()  # fresh arrays and dicts, equal values
    assert write_plan_log(**again) == log
    reordered = {**again, "metadata": dict(reversed(list(METADATA.items())))}
    assert write_plan_log(**reordered) == log
    assert b"mcap-python" not in log


def test_different_inputs_give_different_bytes(log: bytes) -> None:
    changed = make_inputs()
    changed["series"]["/torques"]["tau2"][-1] = np.nextafter(
        changed["series"]["/torques"]["tau2"][-1], np.inf
    )
    assert write_plan_log(**changed) != log


# --- streaming ------------------------------------------------------------------------

OBSTACLE = np.array([[0.5, 0.5], [0.7, 0.5], [0.7, 0.7], [0.5, 0.7]])


def test_block_size_changes_no_byte(monkeypatch: pytest.MonkeyPatch) -> None:
    n = 12_001
    arguments = {**make_inputs(n=n, seed=7), "outlines": [OBSTACLE]}
    streamed = write_plan_log(**arguments)
    chunks = [
        r
        for r in StreamReader(io.BytesIO(streamed), emit_chunks=True).records
        if isinstance(r, Chunk)
    ]
    assert len(chunks) > 4  # chunks span blocks, and blocks close chunks part-way
    assert n > mcap_writer.BLOCK_SAMPLES
    for block in (1, 7, 1000, n):  # n: every message made at once, as before streaming
        monkeypatch.setattr(mcap_writer, "BLOCK_SAMPLES", block)
        assert write_plan_log(**arguments) == streamed, f"BLOCK_SAMPLES={block}"


def test_largest_arm_log_peaks_near_its_own_size() -> None:
    # The service's largest plan: the arm at 10 kHz for 10 s, every channel of
    # service.planning's log (random values, which print long and compress badly).
    arguments = {**make_inputs(n=100_001, seed=5), "outlines": [OBSTACLE]}
    tracemalloc.start()
    try:
        log = write_plan_log(**arguments)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(log) > 30 * 2**20
    # ~6 MiB beyond the file itself when measured; materialising every message took
    # ~470 MiB beyond it.
    assert peak - len(log) < 24 * 2**20, (peak, len(log))


class CountingDeadline(Deadline):
    __slots__ = ("checks", "limit")

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.checks = 0
        self.limit = limit

    def check(self, what: str) -> None:
        self.checks += 1
        if self.checks > self.limit:
            raise CancelledError(f"{what}: cancelled by the caller")


def test_deadline_is_checked_per_block_and_chunk() -> None:
    n = 3001
    arguments = make_inputs(n=n, seed=n)
    counting = CountingDeadline(limit=10**9)
    data = write_plan_log(**arguments, deadline=counting)
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    blocks = -(-n // mcap_writer.BLOCK_SAMPLES)
    assert counting.checks == blocks + len(summary.chunk_indexes)
    with pytest.raises(CancelledError, match="the log"):
        write_plan_log(**arguments, deadline=CountingDeadline(limit=2))


# --- rejection ------------------------------------------------------------------------


def _nan_in(name: str) -> dict[str, Any]:
    bad = make_inputs(n=8)
    if name == "t":
        bad["t"] = bad["t"].copy()
        bad["t"][3] = np.nan
    elif name == "series":
        bad["series"]["/joints"]["q2"][5] = np.nan
    elif name == "series_inf":
        bad["series"]["/inputs"]["u1"][0] = -np.inf
    elif name == "arm_points":
        bad["arm_points"][2, 1, 0] = np.inf
    else:
        bad["request"] = {"duration": float("nan")}
    return bad


@pytest.mark.parametrize(
    ("where", "match"),
    [
        ("t", r"^t: NaN or infinite"),
        ("series", r"series\['/joints'\]\['q2'\]: NaN or infinite"),
        ("series_inf", r"series\['/inputs'\]\['u1'\]: NaN or infinite"),
        ("arm_points", r"^arm_points: NaN or infinite"),
        ("request", r"^request: Out of range float"),
    ],
)
def test_non_finite_values_are_rejected(where: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        write_plan_log(**_nan_in(where))


def _series(n: int = 3, **fields: Any) -> dict[str, Any]:
    return {"/joints": fields or {"q1": np.zeros(n)}}


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"t": np.zeros((3, 1))}, r"^t: expected shape \(N,\)"),
        ({"t": np.array([])}, r"^t: expected shape \(N,\)"),
        ({"t": np.array([0.0, 2.0, 1.0])}, r"^t: expected non-decreasing"),
        ({"t": np.array([-1.0, 0.0, 1.0])}, r"^t: expected times in"),
        ({"series": {"joints": {"q": np.zeros(3)}}}, r"topic 'joints' is not"),
        ({"series": {"/Joints": {"q": np.zeros(3)}}}, r"topic '/Joints' is not"),
        ({"series": {"/joints": {}}}, r"at least one field"),
        ({"series": _series(q1=np.zeros(4))}, r"\['q1'\]: expected shape \(3,\)"),
        ({"series": _series(timestamp=np.zeros(3))}, r"identifiers other than 'timestamp'"),
        ({"series": _series(**{"a b": np.zeros(3)})}, r"identifiers other than"),
        (
            {"series": {"/a_b": {"v": np.zeros(3)}, "/a/b": {"v": np.zeros(3)}}},
            r"clashing schema names",
        ),
        (
            {"series": {"/scene": {"v": np.zeros(3)}}, "arm_points": np.zeros((3, 2, 2))},
            r"'/scene' is reserved",
        ),
        ({"arm_points": np.zeros((3, 2, 3))}, r"^arm_points: expected shape \(3, K, 2\)"),
        ({"arm_points": np.zeros((2, 2, 2))}, r"^arm_points: expected shape \(3, K, 2\)"),
    ],
)
def test_malformed_arguments_are_rejected(changes: dict[str, Any], match: str) -> None:
    arguments = {"request": {}, "metadata": {}, "t": np.arange(3.0), "series": _series()}
    with pytest.raises(ValueError, match=match):
        write_plan_log(**{**arguments, **changes})


def test_non_string_metadata_is_rejected() -> None:
    with pytest.raises(TypeError, match=r"^metadata: expected str"):
        write_plan_log(request={}, metadata={"n": 3}, t=np.arange(3.0), series=_series())  # type: ignore[dict-item]


# --- independent readers --------------------------------------------------------------


def test_pymcap_cli_doctor_accepts_the_log_and_catches_corruption(
    log: bytes, tmp_path: Path
) -> None:
    tool = pymcap_cli()
    if tool is None:
        pytest.skip("pymcap-cli is not installed (test-only: pip install pymcap-cli)")
    good = tmp_path / "plan.mcap"
    good.write_bytes(log)
    report = mcap_doctor(tool, good)
    assert report["returncode"] == 0, report["findings"]
    assert report["summary"]["errors"] == 0 and report["summary"]["warnings"] == 0
    assert report["summary"]["messages"] == N * (len(TOPIC_FIELDS) + 1)

    corrupt = bytearray(log)
    corrupt[corrupt.index(b"zstd") + 64] ^= 0xFF  # inside the first compressed chunk
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(corrupt))
    assert mcap_doctor(tool, bad)["summary"]["errors"] > 0


NODE_CHECK = r"""
const fs = require("node:fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");

async function main() {
  const bytes = fs.readFileSync(process.argv[2]);
  const decompressHandlers = await loadDecompressHandlers();
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const decoder = new TextDecoder();
  const channels = {};
  for (const channel of reader.channelsById.values()) {
    const schema = reader.schemasById.get(channel.schemaId);
    channels[channel.topic] = {
      schema: schema.name, schemaEncoding: schema.encoding,
      rootType: JSON.parse(decoder.decode(schema.data)).type,
      messageEncoding: channel.messageEncoding, logTimes: [], messages: [],
    };
  }
  for await (const message of reader.readMessages()) {
    const entry = channels[reader.channelsById.get(message.channelId).topic];
    entry.logTimes.push(String(message.logTime));
    entry.messages.push(JSON.parse(decoder.decode(message.data)));
  }
  const metadata = [];
  for await (const record of reader.readMetadata()) {
    metadata.push({ name: record.name, metadata: Object.fromEntries(record.metadata) });
  }
  const attachments = [];
  for await (const record of reader.readAttachments()) {
    attachments.push({ name: record.name, mediaType: record.mediaType,
      data: decoder.decode(record.data) });
  }
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  let streamed = 0;
  for (let r = stream.nextRecord(); r != undefined; r = stream.nextRecord()) {
    if (r.type === "Message") streamed += 1;
  }
  if (!stream.done()) throw new Error("stream reader did not reach the closing magic");
  process.stdout.write(JSON.stringify({ library: reader.header.library, streamed,
    channels, metadata, attachments }));
}
main().catch((error) => { process.stderr.write(String(error.stack ?? error)); process.exit(1); });
"""


def test_typescript_mcap_reader_agrees(log: bytes, inputs: dict[str, Any], tmp_path: Path) -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    env = {**os.environ, "NODE_PATH": str(NODE_MODULES)}
    probe = subprocess.run(
        [node, "-e", "require.resolve('@mcap/core'); require.resolve('@mcap/support')"],
        capture_output=True,
        env=env,
        cwd=tmp_path,
        check=False,
    )
    if probe.returncode != 0:
        pytest.skip(
            "node cannot resolve @mcap/core and @mcap/support "
            "(`npm ci` in tests/clients/ts installs them, as .ci/run does)"
        )
    run = run_node(node, NODE_CHECK, log, tmp_path)
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout)
    assert seen["library"] == "holoplan"
    assert seen["streamed"] == N * (len(TOPIC_FIELDS) + 1)
    ns = [str(x) for x in expected_ns(inputs["t"])]
    assert list(seen["channels"]) == [*TOPIC_FIELDS, "/scene"]
    for topic, entry in seen["channels"].items():
        assert entry["schema"] == SCHEMA_NAMES.get(topic, "foxglove.SceneUpdate")
        assert (entry["schemaEncoding"], entry["messageEncoding"]) == ("jsonschema", "json")
        assert entry["rootType"] == "object"
        assert entry["logTimes"] == ns
    for topic, fields in inputs["series"].items():
        messages = seen["channels"][topic]["messages"]
        for field, values in fields.items():
            assert [m[field] for m in messages] == values.tolist()
    scenes = seen["channels"]["/scene"]["messages"]
    assert all(schema_errors(scene, SCENE_SCHEMA) == [] for scene in scenes)
    assert seen["metadata"] == [{"name": "plan", "metadata": METADATA}]
    (attachment,) = seen["attachments"]
    assert (attachment["name"], attachment["mediaType"]) == ("request.json", "application/json")
    assert json.loads(attachment["data"]) == REQUEST


def test_obstacle_outlines_are_drawn_in_every_scene_message(inputs: dict[str, Any]) -> None:
    square = np.array([[0.5, 0.5], [0.7, 0.5], [0.7, 0.7], [0.5, 0.7]])
    triangle = np.array([[-1.0, 0.0], [-0.8, 0.0], [-0.9, 0.2]])
    data = write_plan_log(**inputs, outlines=[square, triangle])
    records = messages_by_topic(data)["/scene"]
    assert len(records) == N
    for _, scene in records:
        assert schema_errors(scene, SCENE_SCHEMA) == []
        arm, obstacles = scene["entities"]
        assert arm["id"] == "arm" and obstacles["id"] == "obstacles"
        assert [line["type"] for line in obstacles["lines"]] == [1, 1]  # LINE_LOOP
        drawn = [[[p["x"], p["y"]] for p in line["points"]] for line in obstacles["lines"]]
        assert drawn == [square.tolist(), triangle.tolist()]
    assert write_plan_log(**inputs, outlines=[square]) == write_plan_log(
        **inputs, outlines=[square]
    )
    with pytest.raises(ValueError, match="needs arm_points"):
        write_plan_log(**{**inputs, "arm_points": None}, outlines=[square])
    with pytest.raises(ValueError, match="outlines"):
        write_plan_log(**inputs, outlines=[square[:2]])


# --- signals on their own time base (timed_series) ------------------------------------

TIMED_FIELDS = {
    "/feedback": ("e_x", "e_y", "e_theta"),
    "/control": ("u1", "u2"),
}
GAIN_FIELDS = {"/gains": ("k1", "k2")}


def make_timed(
    t: np.ndarray, steps: int, seed: int = 0
) -> list[tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]]:
    """A controller at ~1 kHz over ``t``'s span, some steps exactly at samples of ``t``
    and some repeated; and a group of three steps, all tied with ``t``'s first sample."""
    rng = np.random.default_rng(seed)
    own = np.cumsum(np.concatenate([[0.0], rng.uniform(0.0, 2e-3, steps - 1)]))
    own *= t[-1] / own[-1] if own[-1] > 0 else 1.0
    ties = rng.choice(t, size=min(steps // 4, t.size))
    t2 = np.sort(np.concatenate([own[: steps - ties.size], ties]))
    t2[1::7] = t2[0::7][: t2[1::7].size]  # repeated times too
    t2 = np.sort(t2)
    controller = {
        topic: {field: rng.standard_normal(steps) * 10.0 ** rng.integers(-9, 9) for field in fields}
        for topic, fields in TIMED_FIELDS.items()
    }
    controller["/control"]["u1"][: len(AWKWARD_FLOATS)] = AWKWARD_FLOATS[:steps]
    gains = {
        topic: {f: rng.standard_normal(3) for f in fields} for topic, fields in GAIN_FIELDS.items()
    }
    return [(t2, controller), (np.full(3, t[0]), gains)]


def timed_inputs(n: int = N, steps: int = 200, seed: int = 0) -> dict[str, Any]:
    inputs = make_inputs(n=n, seed=seed)
    return {**inputs, "timed_series": make_timed(inputs["t"], steps, seed)}


def expected_file_order(arguments: Mapping[str, Any]) -> list[tuple[str, int, int]]:
    """(topic, sequence, log time) of every message in the order the docstring promises:
    by log time; ties to the main time base (series then /scene per sample), then the
    timed groups in order, each sample's messages in topic order."""
    main = [*arguments["series"]] + (["/scene"] if arguments.get("arm_points") is not None else [])
    sources = [(arguments["t"], main)]
    sources += [(t2, list(group)) for t2, group in arguments.get("timed_series", ())]
    samples = sorted(
        (ns, s, i)
        for s, (times, _) in enumerate(sources)
        for i, ns in enumerate(expected_ns(np.asarray(times)))
    )
    return [(topic, i, ns) for ns, s, i in samples for topic in sources[s][1]]


@pytest.fixture(scope="module")
def timed() -> dict[str, Any]:
    return timed_inputs()


@pytest.fixture(scope="module")
def timed_log(timed: dict[str, Any]) -> bytes:
    return write_plan_log(**timed)


def test_no_timed_series_changes_no_byte(log: bytes, inputs: dict[str, Any]) -> None:
    assert write_plan_log(**inputs, timed_series=()) == log
    assert write_plan_log(**inputs, timed_series=[]) == log


def test_timed_series_are_channels_after_the_series_and_scene(
    timed_log: bytes, timed: dict[str, Any]
) -> None:
    summary = make_reader(io.BytesIO(timed_log)).get_summary()
    assert summary is not None
    channels = sorted(summary.channels.values(), key=lambda c: c.id)
    assert [c.topic for c in channels] == [*TOPIC_FIELDS, "/scene", *TIMED_FIELDS, *GAIN_FIELDS]
    timed_names = {"/feedback": "holoplan.Feedback", "/control": "holoplan.Control"}
    for channel in channels[len(TOPIC_FIELDS) + 1 :]:
        schema = summary.schemas[channel.schema_id]
        assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema")
        assert schema.name == {**timed_names, "/gains": "holoplan.Gains"}[channel.topic]
        properties = json.loads(schema.data)["properties"]
        fields = {**TIMED_FIELDS, **GAIN_FIELDS}[channel.topic]
        assert list(properties) == ["timestamp", *fields]
        # the same schema as the series channel of that topic would have
        alone = write_plan_log(
            request={},
            metadata={},
            t=np.zeros(1),
            series={channel.topic: dict.fromkeys(fields, np.zeros(1))},
        )
        (same,) = make_reader(io.BytesIO(alone)).get_summary().schemas.values()  # type: ignore[union-attr]
        assert (same.name, same.data) == (schema.name, schema.data)
    statistics = summary.statistics
    assert statistics is not None
    steps, gain_steps = (t2.size for t2, _ in timed["timed_series"])
    counts = {c.topic: statistics.channel_message_counts[c.id] for c in channels}
    assert counts == {
        **dict.fromkeys([*TOPIC_FIELDS, "/scene"], N),
        **dict.fromkeys(TIMED_FIELDS, steps),
        **dict.fromkeys(GAIN_FIELDS, gain_steps),
    }
    assert statistics.message_count == sum(counts.values())
    every_time = [ns for _, _, ns in expected_file_order(timed)]
    assert (statistics.message_start_time, statistics.message_end_time) == (
        min(every_time),
        max(every_time),
    )


def test_timed_series_read_back_exactly_in_log_time_order(
    timed_log: bytes, timed: dict[str, Any]
) -> None:
    expected = expected_file_order(timed)
    (controller_t, _), (gains_t, _) = timed["timed_series"]
    main_ns, controller_ns = expected_ns(timed["t"]), expected_ns(controller_t)
    # ties across the time bases, and within the controller's
    assert len(set(main_ns) & set(controller_ns)) > 10
    assert set(expected_ns(gains_t)) <= set(main_ns) & set(controller_ns)
    assert len(set(controller_ns)) < len(controller_ns) - 10
    ns_ties = [ns for _, _, ns in expected]
    # The file's own order (a streaming reader's), CRCs checked.
    streamed = list(StreamReader(io.BytesIO(timed_log), validate_crcs=True).records)
    topics = {r.id: r.topic for r in streamed if isinstance(r, Channel)}
    in_file = [
        (topics[r.channel_id], r.sequence, r.log_time) for r in streamed if isinstance(r, Message)
    ]
    assert in_file == expected
    # The indexed reader: every message of every channel, values and times exact.
    by_topic = messages_by_topic(timed_log)
    sources = [(timed["t"], timed["series"]), *timed["timed_series"]]
    for times, group in sources:
        ns = expected_ns(times)
        for topic, fields in group.items():
            records = by_topic.pop(topic)
            assert [m.sequence for m, _ in records] == list(range(len(ns)))
            assert [m.log_time for m, _ in records] == ns
            assert [m.publish_time for m, _ in records] == ns
            stamps = [d["timestamp"] for _, d in records]
            assert [s["sec"] * 1_000_000_000 + s["nsec"] for s in stamps] == ns
            for field, values in fields.items():
                assert [d[field].hex() for _, d in records] == [v.hex() for v in values.tolist()]
            for message, decoded in records:
                assert list(decoded) == ["timestamp", *fields]
                assert message.data == json.dumps(decoded, separators=(",", ":")).encode()
    assert list(by_topic) == ["/scene"]
    log_times = [m.log_time for _, _, m in make_reader(io.BytesIO(timed_log)).iter_messages()]
    assert log_times == sorted(ns_ties)


def test_timed_series_messages_validate_against_their_schema(timed_log: bytes) -> None:
    reader = make_reader(io.BytesIO(timed_log))
    for schema, _, message in reader.iter_messages(topics=[*TIMED_FIELDS, *GAIN_FIELDS]):
        assert schema is not None
        assert schema_errors(json.loads(message.data), json.loads(schema.data)) == []


def test_timed_series_alone_and_before_the_main_time_base() -> None:
    t = np.array([1.0, 2.0])
    group = (np.array([0.0, 0.5, 1.0, 3.0]), {"/control": {"u": np.arange(4.0)}})
    data = write_plan_log(request={}, metadata={}, t=t, series={}, timed_series=[group])
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and summary.statistics is not None
    assert [c.topic for c in summary.channels.values()] == ["/control"]
    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == 3 * 10**9
    series = {"/joints": {"q": np.array([5.0, 6.0])}}
    data = write_plan_log(request={}, metadata={}, t=t, series=series, timed_series=[group])
    order = [
        (channel.topic, message.log_time)
        for _, channel, message in make_reader(io.BytesIO(data)).iter_messages()
    ]
    ns = 10**9
    assert order == [
        ("/control", 0),
        ("/control", ns // 2),
        ("/joints", ns),
        ("/control", ns),
        ("/joints", 2 * ns),
        ("/control", 3 * ns),
    ]


@pytest.mark.parametrize(
    ("n", "steps", "delay"),
    [(1, 1, 0.0), (N, 200, 0.0), (N, 200, 0.25), (3001, 4000, 0.0)],
    ids=["one sample", "one chunk", "controller first", "several chunks"],
)
def test_timed_file_is_byte_for_byte_what_the_mcap_writer_writes(
    n: int, steps: int, delay: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    arguments = timed_inputs(n=n, steps=steps, seed=n)
    arguments["t"] = arguments["t"] + delay  # delayed: the controller's channels log first
    data = write_plan_log(**arguments)
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and summary.statistics is not None
    first = next(iter(summary.statistics.channel_message_counts))
    assert summary.channels[first].topic == ("/feedback" if delay else "/inputs")
    if n > N:
        chunks = [
            r
            for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
            if isinstance(r, Chunk)
        ]
        assert len(chunks) > 2
    assert rewritten_by_mcap(data, monkeypatch) == data


def test_timed_block_size_changes_no_byte(monkeypatch: pytest.MonkeyPatch) -> None:
    n, steps = 6001, 9000
    arguments = {**timed_inputs(n=n, steps=steps, seed=11), "outlines": [OBSTACLE]}
    streamed = write_plan_log(**arguments)
    chunks = [
        r
        for r in StreamReader(io.BytesIO(streamed), emit_chunks=True).records
        if isinstance(r, Chunk)
    ]
    assert len(chunks) > 4
    assert n > mcap_writer.BLOCK_SAMPLES
    for block in (1, 7, 1000, n + steps + 3):  # the last: every message made at once
        monkeypatch.setattr(mcap_writer, "BLOCK_SAMPLES", block)
        assert write_plan_log(**arguments) == streamed, f"BLOCK_SAMPLES={block}"


def test_largest_arm_log_with_a_controller_peaks_near_its_own_size() -> None:
    # The largest plan (100,001 samples) with a 30,000-step controller group.
    arguments = {**timed_inputs(n=100_001, steps=30_000, seed=5), "outlines": [OBSTACLE]}
    tracemalloc.start()
    try:
        log = write_plan_log(**arguments)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(log) > 30 * 2**20
    assert peak - len(log) < 24 * 2**20, (peak, len(log))


def test_deadline_is_checked_per_block_and_chunk_with_timed_series() -> None:
    n, steps = 3001, 2500
    arguments = timed_inputs(n=n, steps=steps, seed=n)
    counting = CountingDeadline(limit=10**9)
    data = write_plan_log(**arguments, deadline=counting)
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    samples = n + sum(t2.size for t2, _ in arguments["timed_series"])
    blocks = -(-samples // mcap_writer.BLOCK_SAMPLES)
    assert counting.checks == blocks + len(summary.chunk_indexes)
    with pytest.raises(CancelledError, match="the log"):
        write_plan_log(**arguments, deadline=CountingDeadline(limit=2))


def test_pymcap_cli_doctor_accepts_a_log_with_timed_series(
    timed_log: bytes, timed: dict[str, Any], tmp_path: Path
) -> None:
    tool = pymcap_cli()
    if tool is None:
        pytest.skip("pymcap-cli is not installed (test-only: pip install pymcap-cli)")
    for name, data in (
        ("timed.mcap", timed_log),
        ("chunks.mcap", write_plan_log(**timed_inputs(n=3001, steps=4000, seed=2))),
    ):
        path = tmp_path / name
        path.write_bytes(data)
        report = mcap_doctor(tool, path)
        assert report["returncode"] == 0, report["findings"]
        assert report["summary"]["errors"] == 0 and report["summary"]["warnings"] == 0
    assert mcap_doctor(tool, tmp_path / "timed.mcap")["summary"]["messages"] == len(
        expected_file_order(timed)
    )


def _timed(t2: Any = None, **fields: Any) -> dict[str, Any]:
    group = {"/control": fields or {"u": np.zeros(4)}}
    return {"timed_series": [(np.arange(4.0) if t2 is None else t2, group)]}


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        (_timed(np.zeros((4, 1))), r"^timed_series\[0\] t: expected shape \(N,\) with N >= 1"),
        (_timed(np.array([]), u=np.zeros(0)), r"^timed_series\[0\] t: expected shape \(N,\)"),
        (_timed(np.array([0.0, 2.0, 1.0, 3.0])), r"^timed_series\[0\] t: expected non-decreasing"),
        (_timed(np.array([-1.0, 0.0, 1.0, 2.0])), r"^timed_series\[0\] t: expected times in"),
        (_timed(np.array([0.0, np.nan, 1.0, 2.0])), r"^timed_series\[0\] t: NaN or infinite"),
        (_timed(u=np.array([0.0, 1.0, np.nan, 2.0])), r"\['/control'\]\['u'\]: NaN or infinite"),
        (_timed(u=np.array([0.0, np.inf, 1.0, 2.0])), r"\['/control'\]\['u'\]: NaN or infinite"),
        (_timed(u=np.zeros(3)), r"^timed_series\[0\]\['/control'\]\['u'\]: expected shape \(4,\)"),
        (_timed(timestamp=np.zeros(4)), r"identifiers other than 'timestamp'"),
        ({"timed_series": [(np.arange(4.0), {})]}, r"^timed_series\[0\]: expected at least one"),
        (
            {"timed_series": [(np.arange(4.0), {"/control": {}})]},
            r"^timed_series\[0\]\['/control'\]: expected at least one field",
        ),
        (
            {"timed_series": [(np.arange(4.0), {"control": {"u": np.zeros(4)}})]},
            r"^timed_series\[0\]: topic 'control' is not",
        ),
        (
            {"timed_series": [(np.arange(4.0), {"/joints": {"u": np.zeros(4)}})]},
            r"^timed_series\[0\]: topic '/joints' is already in series",
        ),
        (
            {
                "arm_points": np.zeros((3, 2, 2)),
                "timed_series": [(np.arange(4.0), {"/scene": {"u": np.zeros(4)}})],
            },
            r"^timed_series\[0\]: topic '/scene' is already in series",
        ),
        (
            {"timed_series": [_timed()["timed_series"][0], _timed()["timed_series"][0]]},
            r"^timed_series\[1\]: topic '/control' is already in timed_series\[0\]",
        ),
        (
            {
                "series": {"/jo_ints": {"q": np.zeros(3)}},
                "timed_series": [(np.arange(4.0), {"/jo/ints": {"u": np.zeros(4)}})],
            },
            r"^timed_series\[0\]: .* 'holoplan.JoInts', clashing with topic '/jo_ints'",
        ),
    ],
)
def test_malformed_timed_series_are_rejected(changes: dict[str, Any], match: str) -> None:
    arguments = {"request": {}, "metadata": {}, "t": np.arange(3.0), "series": _series()}
    with pytest.raises(ValueError, match=match):
        write_plan_log(**{**arguments, **changes})
