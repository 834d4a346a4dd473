"""A fast writer of MCAP files of JSON channels (service.artefacts.channel): the records
laid out byte for byte as ``mcap.writer.Writer`` lays out the same ones, chunked, zstd,
indexed, made a block of samples at a time with numpy instead of a Python call per
message. The layout, the speed and the memory are in docs/mcap.md.
"""

from __future__ import annotations

import functools
import io
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence

import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC
from numpy.typing import NDArray

from planner import Deadline
from service.artefacts.channel import NSEC_PIECE, BinaryChannel, Channel, Source
from service.artefacts.number_text import byte_lengths, float_texts, stamp_texts

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = "holoplan"
"""MCAP header ``library``: fixed, so the file does not change with the mcap version."""
MCAP_MAGIC = bytes(MCAP0_MAGIC)
"""The bytes that open and close every MCAP file."""
COMPRESSION_NAME = "zstd"
"""Chunk compression: deterministic, the MCAP default, and read by every MCAP reader."""
COMPRESSION_LEVEL = 1
"""zstd level of the chunks. On plan logs it is faster than the library default 3 and
compresses as well or better (benchmarks/storage.py measures the trade-off)."""
CHUNK_SIZE = 1024 * 1024
"""Bytes of uncompressed records after which a chunk is closed (the mcap default)."""

# The messages are made a block of samples at a time and dropped once the chunks they fill
# are compressed, so a log's peak is its output plus about one block and one chunk. Chunks
# are cut by record sizes only, never by blocks: BLOCK_SAMPLES changes no byte of the file.
BLOCK_SAMPLES = 512
"""Samples whose messages (every channel's) are made at a time, counted over all time
bases: ~1.4 MB of records for the arm. The tests' 100,001-sample arm log (random
values, 40 MiB) peaks (tracemalloc) 10 MiB above its own size with it, 5 MiB with 128
(and takes 15% longer) and 56 MiB with 4096 (no faster): a block's texts and the list of
its pieces live until its records are joined."""

_MESSAGE_HEADER = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel_id", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)
"""A Message record up to its data: opcode, record length, then the message fields."""
_RECORD_START_SIZE = 1 + 8
"""Bytes of a record before its fields: opcode, then the fields' length."""
_MESSAGE_FIELDS_SIZE = _MESSAGE_HEADER.itemsize - _RECORD_START_SIZE
"""Bytes of a Message record's fields before its data (channel id to publish time)."""
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
"""One entry of a MessageIndex record: a message's log time and offset in its chunk."""
_MESSAGE_INDEX_START = struct.Struct("<BQHI")
"""A MessageIndex record up to its entries: opcode, length, channel id, entries' bytes."""
_CHUNK_START = struct.Struct(f"<BQQQQII{len(COMPRESSION_NAME)}sQ")
"""A Chunk record up to its compressed records: opcode, length, start and end times,
uncompressed size and CRC, the compression's name (length-prefixed), records' bytes."""
_CHUNK_FIELDS_SIZE = _CHUNK_START.size - 9
"""Bytes of a Chunk record's fields before its compressed records."""
_RECORD_START = struct.Struct("<BQ")
"""A record up to its fields: opcode, fields' length."""
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_ATTACHMENT_INDEX_TIMES = struct.Struct("<QQQQQ")
"""An AttachmentIndex up to its names: offset, length, log and create times, data size."""
_CHANNEL_COUNT = struct.Struct("<HQ")
"""An entry of the Statistics' channel message counts: channel id, messages."""
_STATISTICS_FIELDS = struct.Struct("<QHIIIIQQI")
"""Statistics up to its channel message counts: messages, schemas, channels,
attachments, metadata, chunks, start and end times, the counts' length."""
_MESSAGE_INDEX_OFFSET = struct.Struct("<HQ")
"""An entry of a ChunkIndex's message index offsets: channel id, offset."""
_CHUNK_INDEX_START = struct.Struct("<QQQQI")
"""A ChunkIndex up to its message index offsets: start and end times, chunk offset and
length, the offsets' length."""
_SUMMARY_OFFSET_FIELDS = struct.Struct("<BQQ")
"""A SummaryOffset's fields: group opcode, start and length."""
_FOOTER_START = struct.Struct("<BQQQ")
"""A Footer record up to its CRC, which covers these bytes too."""
_FOOTER_FIELDS_SIZE = 8 + 8 + 4
"""Bytes of a Footer record's fields: summary start, summary offset start, CRC."""


def encode(
    *,
    attachment: tuple[str, str, bytes],
    metadata: tuple[str, Mapping[str, str]],
    sources: Sequence[Source],
    deadline: Deadline | None = None,
) -> bytes:
    """The MCAP file: one message per channel and sample of each source, in time order,
    beside one attachment ``(name, media type, data)`` (log and create times 0) and one
    metadata record ``(name, entries)``, its entries in the given order.

    Channels are numbered from 1 (each with its own schema, of the same id) source by
    source. The message of a source's channel at its sample ``i`` is the channel's
    message at sample ``i``, logged and published at the source's ``log_times[i]`` ns
    with sequence number ``i``. Samples are merged by log time, ties in source order,
    each sample's messages in channel order.
    """
    out = _Output()
    out.add(MCAP_MAGIC)
    out.add(_HEADER_RECORD)
    attachment_name, media_type, data = attachment
    names = _string(attachment_name) + _string(media_type)
    # Log and create times 0, the name and media type, the data; then the CRC of those.
    fields = _U64.pack(0) * 2 + names + _U64.pack(len(data)) + data
    attachment_record = _record(Opcode.ATTACHMENT, fields, _U32.pack(zlib.crc32(fields)))
    attachment_offset = out.add(attachment_record)
    attachment_index = _record(
        Opcode.ATTACHMENT_INDEX,
        _ATTACHMENT_INDEX_TIMES.pack(attachment_offset, len(attachment_record), 0, 0, len(data)),
        names,
    )
    metadata_name, entries = metadata
    metadata_record = _record(Opcode.METADATA, _string(metadata_name), _string_map(entries))
    metadata_index = _record(
        Opcode.METADATA_INDEX,
        _U64.pack(out.add(metadata_record)),
        _U64.pack(len(metadata_record)),
        _string(metadata_name),
    )
    channels = [channel for source in sources for channel in source.channels]
    definitions = [
        _definitions(
            number,
            channel.schema_name,
            channel.schema,
            channel.topic,
            channel.schema_encoding,
            channel.message_encoding,
            channel.metadata,
        )
        for number, channel in enumerate(channels, start=1)
    ]
    schemas = b"".join(schema for schema, _ in definitions)
    channel_records = b"".join(channel for _, channel in definitions)

    chunks = _Chunks(out, b"".join(map(b"".join, definitions)), deadline)
    first_ids = np.cumsum([1] + [len(source.channels) for source in sources])
    counts: dict[int, int] = {}
    written = [
        (source, int(first_id))
        for source, first_id in zip(sources, first_ids, strict=False)
        if source.channels
    ]
    for source, first_id in written:
        for number in range(first_id, first_id + len(source.channels)):
            counts[number] = source.log_times.size
    for parts, order in _blocks([source.log_times for source, _ in written]):
        if deadline is not None:
            deadline.check("the log")
        chunks.add(
            _Block([(*written[s], start, stop) for s, (start, stop) in enumerate(parts)], order)
        )
    chunks.finish()
    out.add(_record(Opcode.DATA_END, _U32.pack(out.crc)))

    if chunks.indexes:
        start_time, end_time = chunks.start_time, chunks.end_time
    else:  # no channel: the main time base's span, as for a log of messages
        start_time = int(sources[0].log_times.min())
        end_time = int(sources[0].log_times.max())
    # In the order of each channel's first message, as mcap's writer counts them.
    channel_counts = b"".join(_CHANNEL_COUNT.pack(number, counts[number]) for number in chunks.seen)
    statistics = _record(
        Opcode.STATISTICS,
        _STATISTICS_FIELDS.pack(
            sum(counts.values()),
            len(channels),  # schemas
            len(channels),
            1,  # attachments
            1,  # metadata
            len(chunks.indexes),
            start_time,
            end_time,
            len(channel_counts),
        ),
        channel_counts,
    )
    summary_start = out.offset
    summary = bytearray()
    offsets: list[bytes] = []
    for opcode, group in (
        (Opcode.SCHEMA, schemas),
        (Opcode.CHANNEL, channel_records),
        (Opcode.STATISTICS, statistics),
        (Opcode.CHUNK_INDEX, b"".join(chunks.indexes)),
        (Opcode.ATTACHMENT_INDEX, attachment_index),
        (Opcode.METADATA_INDEX, metadata_index),
    ):
        offsets.append(
            _record(
                Opcode.SUMMARY_OFFSET,
                _SUMMARY_OFFSET_FIELDS.pack(opcode, summary_start + len(summary), len(group)),
            )
        )
        summary += group
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(offsets)
    footer_start = _FOOTER_START.pack(
        Opcode.FOOTER, _FOOTER_FIELDS_SIZE, summary_start, summary_offset_start
    )
    summary_crc = zlib.crc32(footer_start, zlib.crc32(summary))
    out.add(summary)
    out.add(footer_start + _U32.pack(summary_crc))
    out.add(MCAP_MAGIC)
    return out.getvalue()


class _Output:
    """The file being written, its length and the CRC of what was added so far.

    One growing buffer: ``getvalue`` hands it over as the file without a copy (CPython's
    ``BytesIO`` shares its buffer with the first ``getvalue``), so the file is never
    held twice.
    """

    def __init__(self) -> None:
        self._file = io.BytesIO()
        self.offset = 0
        """Bytes written so far, B."""
        self.crc = 0
        """CRC-32 of the bytes written so far (the data section's, before DataEnd)."""

    def add(self, data: bytes | bytearray) -> int:
        """Append ``data``; its offset in the file."""
        offset = self.offset
        self._file.write(data)
        self.offset += len(data)
        self.crc = zlib.crc32(data, self.crc)
        return offset

    def getvalue(self) -> bytes:
        """The whole file; nothing may be added after."""
        value = self._file.getvalue()
        self._file.close()
        return value


def _blocks(
    times: Sequence[NDArray[np.uint64]],
) -> Iterator[tuple[list[tuple[int, int]], NDArray[np.intp] | None]]:
    """The samples of time bases ``times``, merged by time (ties in the order of
    ``times``), BLOCK_SAMPLES at a time: each block as the range ``(start, stop)`` it
    takes of every time base, and which time base each of its samples is from, in
    merged order (None when all are from one).

    The first BLOCK_SAMPLES merged samples are among the next BLOCK_SAMPLES of each
    time base, so each block merges only those: whatever the block size, the samples
    come in the same order.
    """
    block = BLOCK_SAMPLES
    positions = [0] * len(times)
    while True:
        candidates = [
            base[position : position + block]
            for base, position in zip(times, positions, strict=True)
        ]
        sizes = [candidate.size for candidate in candidates]
        busy = [index for index, size in enumerate(sizes) if size]
        if not busy:
            return
        order: NDArray[np.intp] | None = None
        if len(busy) == 1:
            taken = [0] * len(times)
            taken[busy[0]] = sizes[busy[0]]
        else:
            labels = np.repeat(np.arange(len(times)), sizes)
            order = labels[np.argsort(np.concatenate(candidates), kind="stable")[:block]]
            taken = np.bincount(order, minlength=len(times)).tolist()
        yield [(p, p + k) for p, k in zip(positions, taken, strict=True)], order
        positions = [p + k for p, k in zip(positions, taken, strict=True)]


class _Block:
    """The message records of a block of samples, in file order: sample by sample in the
    merged order of ``_blocks``, each sample's messages in channel order, so that
    streaming readers see the messages in log-time order.

    ``parts`` holds, for each time base, its source, its first channel's id and the
    range ``(start, stop)`` of its samples in the block; ``order`` says which part each
    sample of the block is from (None: all from one). ``data`` is the records back to
    back; offsets (``starts``, ``ends``) are in bytes from its start.
    """

    def __init__(
        self, parts: Sequence[tuple[Source, int, int, int]], order: NDArray[np.intp] | None
    ) -> None:
        made = [
            _binary_records(*part) if _is_binary(part[0]) else _records(*part) for part in parts
        ]
        data = b"".join(records for records, _ in made)
        header = np.concatenate([headers for _, headers in made])
        self.count = header.size
        record_sizes = header["length"] + np.uint64(_RECORD_START_SIZE)
        if order is not None:
            # Message m of the block is message permutation[m] of the parts, back to back.
            widths = np.array([len(source.channels) for source, *_ in parts], dtype=np.intp)
            lengths = np.array([stop - start for *_, start, stop in parts], dtype=np.intp)
            firsts = np.cumsum(widths * lengths) - widths * lengths
            ranks = np.empty(order.size, dtype=np.intp)
            for part in range(len(parts)):
                mine = order == part
                ranks[mine] = np.arange(np.count_nonzero(mine))
            counts = widths[order]
            ends = np.cumsum(counts)
            permutation = np.repeat(firsts[order] + ranks * counts - (ends - counts), counts)
            permutation += np.arange(self.count)
            stops = np.cumsum(record_sizes, dtype=np.uint64)
            begins = (stops - record_sizes)[permutation].tolist()
            data = b"".join(
                [data[a:b] for a, b in zip(begins, stops[permutation].tolist(), strict=True)]
            )
            header = header[permutation]
            record_sizes = record_sizes[permutation]
        self.data = data
        self.header = header
        self.ends: NDArray[np.uint64] = np.cumsum(record_sizes, dtype=np.uint64)
        self.starts: NDArray[np.uint64] = self.ends - record_sizes

    def records(self, start: int, stop: int) -> bytes:
        """Records ``start:stop``, concatenated."""
        return self.data[int(self.starts[start]) : int(self.ends[stop - 1])]


def _is_binary(source: Source) -> bool:
    """Whether the source's channels are binary (:class:`BinaryChannel`), not JSON."""
    return bool(source.channels) and isinstance(source.channels[0], BinaryChannel)


def _message_headers(
    source: Source, first_id: int, start: int, stop: int, sizes: NDArray[np.uint64]
) -> NDArray[np.void]:
    """The Message headers of samples ``start:stop`` of ``source``, sample by sample,
    each sample's in channel order (ids from ``first_id``); ``sizes`` (n, width): each
    message's data, B."""
    width = len(source.channels)
    n = stop - start
    header = np.empty(n * width, dtype=_MESSAGE_HEADER)
    header["opcode"] = Opcode.MESSAGE
    header["length"] = sizes.ravel() + np.uint64(_MESSAGE_FIELDS_SIZE)
    header["channel_id"] = np.tile(np.arange(first_id, first_id + width, dtype=np.uint16), n)
    header["sequence"] = np.repeat(np.arange(start, stop, dtype=np.uint32), width)
    header["log_time"] = np.repeat(source.log_times[start:stop], width)
    header["publish_time"] = header["log_time"]
    return header


def _binary_records(
    source: Source, first_id: int, start: int, stop: int
) -> tuple[bytes, NDArray[np.void]]:
    """The message records of samples ``start:stop`` of a source of binary channels, as
    :func:`_records` makes a JSON source's: each message its channel's fixed-size row,
    so a sample's records are one fixed-size row of bytes."""
    channels = [channel for channel in source.channels if isinstance(channel, BinaryChannel)]
    n = stop - start
    width = len(channels)
    rows = [channel.rows(start, stop) for channel in channels]
    sizes = np.tile(np.array([row.shape[1] for row in rows], dtype=np.uint64), (n, 1))
    header = _message_headers(source, first_id, start, stop, sizes)
    if n == 0:
        return b"", header
    item = _MESSAGE_HEADER.itemsize
    header_bytes = header.view(np.uint8).reshape(n, width, item)
    out = np.empty((n, width * item + sum(row.shape[1] for row in rows)), dtype=np.uint8)
    position = 0
    for c, row in enumerate(rows):
        out[:, position : position + item] = header_bytes[:, c]
        position += item
        out[:, position : position + row.shape[1]] = row
        position += row.shape[1]
    return out.tobytes(), header


def _records(
    source: Source, first_id: int, start: int, stop: int
) -> tuple[bytes, NDArray[np.void]]:
    """The message records of samples ``start:stop`` of ``source``, back to back, sample
    by sample, each sample's in channel order (ids from ``first_id``); and their headers.

    Every number is written once, all of a kind in one call (a sample's timestamp once
    for all its messages), and the records are joined once: the list of their pieces
    is one sample's layout repeated, each varying piece filled in for all samples at
    once by slice assignment (a record's header with its message's opening, its
    timestamp, each float).
    """
    channels = [channel for channel in source.channels if isinstance(channel, Channel)]
    times = source.log_times[start:stop]
    n = times.size
    width = len(channels)
    if n == 0:
        return b"", np.empty(0, dtype=_MESSAGE_HEADER)
    stamps = stamp_texts(times)
    stamp_sizes = byte_lengths(stamps) - np.uint64(len(NSEC_PIECE))
    values = np.array([column[start:stop] for channel in channels for column in channel.columns])
    texts, text_sizes = float_texts(values)
    text_sizes = text_sizes.reshape(-1, n)
    layout: list[bytes | None] = []
    """One sample's records: None where they differ by sample, filled in below."""
    fills: list[tuple[int, list[bytes]]] = []
    openings: list[int] = []
    sizes = np.empty((n, width), dtype=np.uint64)
    first = 0
    for c, channel in enumerate(channels):
        openings.append(len(layout))
        fills.append((len(layout) + 1, stamps))
        layout += [None, None, channel.pieces[2]]
        for slot, piece in zip(channel.slots, channel.pieces[3:], strict=True):
            column = first + slot
            fills.append((len(layout), texts[column * n : (column + 1) * n]))
            layout += [None, piece]
        rows = first + np.array(channel.slots, dtype=np.intp)
        sizes[:, c] = channel.fixed_size + stamp_sizes + text_sizes[rows].sum(axis=0)
        first += len(channel.columns)
    header = _message_headers(source, first_id, start, stop, sizes)
    header_bytes = header.view(np.uint8).reshape(n, width, _MESSAGE_HEADER.itemsize)
    for c, channel in enumerate(channels):
        opening = np.frombuffer(channel.pieces[0], dtype=np.uint8)
        joined = np.empty((n, _MESSAGE_HEADER.itemsize + opening.size), dtype=np.uint8)
        joined[:, : _MESSAGE_HEADER.itemsize] = header_bytes[:, c]
        joined[:, _MESSAGE_HEADER.itemsize :] = opening
        fills.append((openings[c], joined.view(f"V{joined.shape[1]}").ravel().tolist()))
    stride = len(layout)
    pieces = layout * n
    for position, texts_of_samples in fills:
        pieces[position::stride] = texts_of_samples
    return b"".join(pieces), header  # type: ignore[arg-type]


class _Chunks:
    """The chunks of the file, written to ``out`` as blocks of messages fill them, each
    followed by its message indexes; the first opens with the schemas and channels.

    Chunks are cut where mcap's writer cuts them: a chunk is closed after the message
    that takes its uncompressed size (opening included) past CHUNK_SIZE.
    """

    def __init__(self, out: _Output, opening: bytes, deadline: Deadline | None) -> None:
        self._out = out
        self._deadline = deadline
        self._parts: list[bytes] = [opening]
        """The open chunk's uncompressed records so far."""
        self._size = len(opening)
        """Their bytes, B."""
        self._times: list[NDArray[np.uint64]] = []
        self._ids: list[NDArray[np.uint16]] = []
        self._offsets: list[NDArray[np.uint64]] = []
        """Log times, channel ids and offsets in the chunk of its messages so far."""
        self.indexes: list[bytes] = []
        """The ChunkIndex record of each chunk written."""
        self.start_time = 2**64
        self.end_time = 0
        """The earliest and latest log time of the messages written, ns."""
        self.seen: dict[int, None] = {}
        """The ids of the channels with a message written, in the order of their first."""

    def add(self, block: _Block) -> None:
        """Add the block's messages, writing every chunk they fill."""
        first = 0
        while first < block.count:
            # The first message whose end takes the open chunk past CHUNK_SIZE closes it.
            limit = max(0, CHUNK_SIZE - self._size + int(block.starts[first]))
            last = max(first, int(np.searchsorted(block.ends, limit, side="right")))
            stop = min(last + 1, block.count)
            self._offsets.append(
                block.starts[first:stop] - block.starts[first] + np.uint64(self._size)
            )
            self._times.append(block.header["log_time"][first:stop])
            self._ids.append(block.header["channel_id"][first:stop])
            self._parts.append(block.records(first, stop))
            self._size += int(block.ends[stop - 1] - block.starts[first])
            if last < block.count:
                self._write()
            first = stop

    def finish(self) -> None:
        """Write the open chunk, if it holds any message."""
        if self._times:
            self._write()

    def _write(self) -> None:
        """Write the open chunk and its message indexes, and open a new one."""
        if self._deadline is not None:
            self._deadline.check("the log")
        out = self._out
        records = b"".join(self._parts)
        self._parts = []
        times = np.concatenate(self._times)
        ids = np.concatenate(self._ids)
        offsets = np.concatenate(self._offsets)
        self._size, self._times, self._ids, self._offsets = 0, [], [], []
        # A compressor per chunk: ZstdCompressor objects must not be shared between threads.
        compressed = zstandard.ZstdCompressor(level=COMPRESSION_LEVEL).compress(records)
        start_time, end_time = int(times.min()), int(times.max())
        chunk_start = out.add(
            _CHUNK_START.pack(
                Opcode.CHUNK,
                _CHUNK_FIELDS_SIZE + len(compressed),
                start_time,
                end_time,
                len(records),
                zlib.crc32(records),
                len(COMPRESSION_NAME),
                COMPRESSION_NAME.encode(),
                len(compressed),
            )
        )
        out.add(compressed)
        chunk_length = out.offset - chunk_start
        index_offsets: dict[int, int] = {}
        index_start = out.offset
        # One message index per channel, in the order of the channel's first message.
        present, firsts = np.unique(ids, return_index=True)
        for channel_id in present[np.argsort(firsts)].tolist():
            self.seen.setdefault(channel_id)
            mine = ids == channel_id
            entries = np.empty(int(mine.sum()), dtype=_INDEX_ENTRY)
            entries["log_time"] = times[mine]
            entries["offset"] = offsets[mine]
            body = entries.tobytes()
            index_offsets[channel_id] = out.add(
                _MESSAGE_INDEX_START.pack(
                    Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body)
                )
                + body
            )
        self.start_time = min(self.start_time, start_time)
        self.end_time = max(self.end_time, end_time)
        offsets_of_indexes = b"".join(
            _MESSAGE_INDEX_OFFSET.pack(channel_id, offset)
            for channel_id, offset in index_offsets.items()
        )
        self.indexes.append(
            _record(
                Opcode.CHUNK_INDEX,
                _CHUNK_INDEX_START.pack(
                    start_time,
                    end_time,
                    chunk_start,
                    chunk_length,
                    len(offsets_of_indexes),
                ),
                offsets_of_indexes,
                _U64.pack(out.offset - index_start),
                _string(COMPRESSION_NAME),
                _U64.pack(len(compressed)),
                _U64.pack(len(records)),
            )
        )


def _record(opcode: int, *fields: bytes) -> bytes:
    """A record: its opcode, its fields' length, its fields."""
    body = b"".join(fields)
    return _RECORD_START.pack(opcode, len(body)) + body


def _string(value: str) -> bytes:
    """An MCAP string: its UTF-8 length, then its UTF-8 bytes."""
    data = value.encode()
    return _U32.pack(len(data)) + data


def _string_map(mapping: Mapping[str, str]) -> bytes:
    """An MCAP map of strings to strings: its entries' length, then key, value, ..."""
    body = b"".join([_string(key) + _string(value) for key, value in mapping.items()])
    return _U32.pack(len(body)) + body


@functools.lru_cache(maxsize=256)
def _definitions(
    number: int,
    name: str,
    schema: bytes,
    topic: str,
    schema_encoding: str = SCHEMA_ENCODING,
    message_encoding: str = MESSAGE_ENCODING,
    metadata: tuple[tuple[str, str], ...] = (),
) -> tuple[bytes, bytes]:
    """The Schema and Channel records of channel ``number`` (its schema's id too): the
    same in the first chunk and in the summary, and for every log of such channels."""
    schema_record = _record(
        Opcode.SCHEMA,
        _U16.pack(number),
        _string(name),
        _string(schema_encoding),
        _U32.pack(len(schema)),
        schema,
    )
    channel_record = _record(
        Opcode.CHANNEL,
        _U16.pack(number) * 2,  # channel id, schema id
        _string(topic),
        _string(message_encoding),
        _string_map(dict(metadata)),
    )
    return schema_record, channel_record


_HEADER_RECORD = _record(Opcode.HEADER, _string(""), _string(LIBRARY))
"""The file's Header record: no profile, library LIBRARY."""
