"""The MCAP log of a plan (opens in Foxglove and Lichtblick): :func:`write_plan_log`
checks the sampled signals and assembles the channels (one per signal topic, the arm's
``/scene``, a controller's own time bases, the arm's ROS 2 channels), the plan summary
as metadata and the request as attachment, then writes them with
service.artefacts.mcap_writer. The design is in docs/mcap.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner import Deadline
from service.artefacts.channel import (
    MAX_LOG_TIME_S,
    BinaryChannel,
    Source,
    canonical_json,
    check_finite,
    log_times,
    series_channel,
)
from service.artefacts.mcap_writer import encode
from service.artefacts.scene import SCENE_TOPIC, scene_channel

METADATA_NAME = "plan"
REQUEST_ATTACHMENT = "request.json"
REQUEST_MEDIA_TYPE = "application/json"


def write_plan_log(
    *,
    request: Mapping[str, Any],
    metadata: Mapping[str, str],
    t: NDArray[np.float64],
    series: Mapping[str, Mapping[str, NDArray[np.float64]]],
    arm_points: NDArray[np.float64] | None = None,
    outlines: Sequence[NDArray[np.float64]] = (),
    deadline: Deadline | None = None,
    timed_series: Sequence[
        tuple[NDArray[np.float64], Mapping[str, Mapping[str, NDArray[np.float64]]]]
    ] = (),
    binary_series: Sequence[tuple[NDArray[np.float64], Sequence[BinaryChannel]]] = (),
) -> bytes:
    """Encode sampled plan signals as an MCAP file.

    Parameters
    ----------
    request : mapping
        The plan request, JSON-serialisable; stored as attachment ``request.json`` in
        canonical JSON (sorted keys, compact separators).
    metadata : mapping of str to str
        Plan summary, stored as the metadata record ``plan`` (keys sorted).
    t : ndarray, shape (N,), s
        Sample times from 0, non-decreasing, N >= 1. Each becomes the log and publish
        time ``round(t * 1e9)`` ns of that sample's messages.
    series : mapping of topic to (mapping of field to ndarray, shape (N,))
        One channel per topic (``"/joints"``: lower-case ``/``-separated words), in the
        given order; fields are identifiers other than ``timestamp``, each a JSON
        number in every message, beside ``timestamp`` ``{"sec", "nsec"}``.
    arm_points : ndarray, shape (N, K, 2), m, optional
        Planar points of the arm at each sample (base, joints, link-3 tip, ...); when
        given, channel ``/scene`` carries one ``foxglove.SceneUpdate`` per sample.
    outlines : sequence of ndarray, shape (M_j, 2), m, optional
        Closed outlines drawn in every scene message (obstacles), as LINE_LOOPs of
        entity ``obstacles``; only with ``arm_points``.
    deadline : Deadline, optional
        Checked before each block of samples is made and before each chunk is written.
    timed_series : sequence of (ndarray, shape (M,), s; mapping of topic to (mapping of
            field to ndarray, shape (M,))), optional
        Signals on their own time base (a controller's steps): each group ``(t2,
        topics)`` is written like ``series`` (one channel per topic, same schemas and
        messages), with one message per topic at each of its times ``t2``, M >= 1,
        checked like ``t``; message ``j`` has sequence number ``j``. Topics are unique
        across ``series``, every group and ``/scene`` (with ``arm_points``). Channel ids
        follow ``series``, ``/scene``, then the groups in the given order.
    binary_series : sequence of (ndarray, shape (M,), s; sequence of BinaryChannel), optional
        Binary (ROS 2 CDR) channels on time bases of their own (service.artefacts.ros2),
        after every other: each group's channels have one message per time, made from
        values of M samples each; topics unique across the whole file.

    Messages are in log-time order in the file (as streaming readers want them). Ties
    go to the main time base ``t`` first, its samples in order, each sample's messages
    in ``series`` order then ``/scene``; then to each group of ``timed_series`` in the
    given order, its steps in order, each step's messages in topic order. Without
    ``timed_series`` that is simply sample by sample.

    Returns
    -------
    bytes
        The MCAP file: chunked, zstd-compressed, indexed; the same for the same inputs.

    Raises
    ------
    ValueError
        A shape is wrong, a name is not allowed or taken twice (a topic, or the schema
        name it gives), ``t`` or a group's times decrease, or any value is NaN or
        infinite (JSON has no such numbers; Foxglove's parser rejects them), in the
        arrays or in ``request``.
    TypeError
        ``metadata`` is not str to str, or ``request`` is not JSON-serialisable.
    """
    times = _times(t, "t")
    n = times.size
    channels = [series_channel(topic, fields, n) for topic, fields in series.items()]
    names = [channel.schema_name for channel in channels]
    if len(set(names)) != len(names):
        raise ValueError(f"series: topics {list(series)} give clashing schema names {names}")
    if arm_points is not None:
        if SCENE_TOPIC in series:
            raise ValueError(f"series: topic {SCENE_TOPIC!r} is reserved for arm_points")
        channels.append(scene_channel(arm_points, n, outlines))
    elif outlines:
        raise ValueError("outlines: drawn in the scene, which needs arm_points")
    sources = [Source(log_times(times), channels)]
    topics = {channel.topic: "series" for channel in channels}
    schema_names = {channel.schema_name: channel.topic for channel in channels}
    for k, (group_t, group) in enumerate(timed_series):
        where = f"timed_series[{k}]"
        group_times = _times(group_t, f"{where} t")
        if not group:
            raise ValueError(f"{where}: expected at least one topic")
        group_channels = []
        for topic, fields in group.items():
            if topic in topics:
                raise ValueError(f"{where}: topic {topic!r} is already in {topics[topic]}")
            channel = series_channel(topic, fields, group_times.size, where)
            if channel.schema_name in schema_names:
                raise ValueError(
                    f"{where}: topic {topic!r} gives schema name {channel.schema_name!r}, "
                    f"clashing with topic {schema_names[channel.schema_name]!r}"
                )
            topics[topic] = where
            schema_names[channel.schema_name] = topic
            group_channels.append(channel)
        sources.append(Source(log_times(group_times), group_channels))
    for k, (group_t, binary) in enumerate(binary_series):
        where = f"binary_series[{k}]"
        group_times = _times(group_t, f"{where} t")
        for binary_channel in binary:
            topic = binary_channel.topic
            if topic in topics:
                raise ValueError(f"{where}: topic {topic!r} is already in {topics[topic]}")
            topics[topic] = where
        sources.append(Source(log_times(group_times), list(binary)))
    request_bytes = canonical_json(request, "request").encode()
    plan_metadata = _metadata(metadata)

    return encode(
        attachment=(REQUEST_ATTACHMENT, REQUEST_MEDIA_TYPE, request_bytes),
        metadata=(METADATA_NAME, plan_metadata),
        sources=sources,
        deadline=deadline,
    )


def _times(t: NDArray[np.float64], where: str) -> NDArray[np.float64]:
    times = np.asarray(t, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"{where}: expected shape (N,) with N >= 1, got {times.shape}")
    check_finite(times, where)
    if times[0] < 0.0 or times[-1] > MAX_LOG_TIME_S:
        raise ValueError(f"{where}: expected times in [0, {MAX_LOG_TIME_S:g}] s")
    if np.any(np.diff(times) < 0.0):
        raise ValueError(f"{where}: expected non-decreasing times")
    return times


def _metadata(metadata: Mapping[str, str]) -> dict[str, str]:
    for key, value in metadata.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"metadata: expected str keys and values, got {key!r}: {value!r}")
    return {key: metadata[key] for key in sorted(metadata)}
