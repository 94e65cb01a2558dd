"""The record of a run: one MCAP file of ROS 2 CDR messages, written as the simulation goes.

Layout (see :mod:`fdo_pin.runlog.schema` for the topics and metadata):

1. header (profile ``ros2``), the :data:`~fdo_pin.runlog.schema.RUN_METADATA` record, the URDF and its
   sidecar as attachments, and a first chunk with the latched ``/robot_description`` and
   ``/tf_static`` messages (at the run's start); flushed to the OS before the first sample;
2. one chunk per :class:`~fdo_pin.runlog.batching.SampleBatch`, zstd at level :data:`ZSTD_LEVEL`
   (0.25 s of samples; messages interleaved in time order, log time = publish time = header stamp =
   the run's start in UTC (``start_time_ns``) + simulation time, in ns, sequence = sample index;
   ``/clock`` says the same time), each followed by its message indexes and flushed to the OS, so a
   killed process leaves every finished chunk readable; the first chunk also holds the schema and
   channel records (where the ``mcap`` writer puts them);
3. at the end (also after Ctrl-C or an error) the :data:`~fdo_pin.runlog.schema.STATUS_METADATA`
   record, then the summary section (schemas, channels, statistics, chunk/attachment/metadata
   indexes) and the footer.

Both metadata records carry a checksum (:mod:`fdo_pin.runlog.integrity`). When a write fails (a full
disk), :meth:`McapWriter.salvage` cuts the file back to its last complete chunk and ends it there.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NamedTuple

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, DataEnd, Footer, Metadata, Statistics
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

try:  # private module of the mcap package: used only if it looks as expected (see _chunk_internals)
    from mcap._chunk_builder import ChunkBuilder
except ImportError:  # pragma: no cover - another mcap version: messages go one by one
    ChunkBuilder = None

from .. import __version__
from ..errors import FdoPinError
from .batching import SampleBatch
from .cdr import (
    CLOCK_SCHEMA,
    CLOCK_SCHEMA_NAME,
    FLOAT64_MULTI_ARRAY_SCHEMA,
    FLOAT64_MULTI_ARRAY_SCHEMA_NAME,
    JOINT_STATE_SCHEMA,
    JOINT_STATE_SCHEMA_NAME,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    STRING_SCHEMA,
    STRING_SCHEMA_NAME,
    TF_MESSAGE_SCHEMA,
    TF_MESSAGE_SCHEMA_NAME,
    clock_rows,
    encode_string,
    encode_tf_messages,
    float64_multi_array_rows,
    joint_state_rows,
    tf_message_rows,
    time_bytes,
)
from .integrity import seal
from .schema import (
    CLOCK_TOPIC,
    JOINT_STATE_TOPICS,
    LATCHED,
    ROBOT_DESCRIPTION_TOPIC,
    RUN_METADATA,
    STATUS_METADATA,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    VOLATILE,
    encode_metadata,
    joint_label,
    offered_qos_profiles,
    run_metadata,
    signal_topics,
    topic_values,
)
from .tf_tree import TfTree

if TYPE_CHECKING:
    from ..sim.simulate import RunInfo

_NO_AUTOMATIC_CHUNKS = 2**62  # chunks end where batches end (Writer.flush), never inside one
_MEDIA_TYPES = {".urdf": "application/xml", ".xml": "application/xml", ".toml": "application/toml"}
# Message record: opcode u8, record length u64, channel_id u16, sequence u32, log_time u64,
# publish_time u64, data (MCAP spec; mcap.records.Message.write)
_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
_ZSTD = b"zstd"
# Chunk record up to its data (MCAP spec; mcap.records.Chunk.write): opcode u8, record length u64,
# message_start_time u64, message_end_time u64, uncompressed_size u64, uncompressed_crc u32,
# compression (u32 length, bytes), data length u64
_CHUNK_HEADER = struct.Struct(f"<BQQQQII{len(_ZSTD)}sQ")
# zstd level of the sample chunks: level 1 takes ~30 % less of a core than mcap's default 3 on these
# chunks (callgrind, the Panda's 14 MiB of CDR: 228 M instructions against 327 M) for 3 % more bytes
ZSTD_LEVEL = 1
# A sample chunk's records are checked by the checksum of its zstd frame (XXH64, verified by every zstd
# decoder), not by MCAP's CRC-32 of them: ``uncompressed_crc`` 0 says "not computed" (MCAP spec), and
# the CRC-32 alone cost a fifth as much as the compression (callgrind: 57 M instructions for the
# Panda's 14 MiB)
_NO_CRC = 0


class McapWriter:
    """Writes one run's MCAP file at ``path`` (a :class:`~fdo_pin.runlog.batching.BatchWriter`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._joint_names: list[str] = []
        self._joint_label = ""  # layout.dim[0].label of the signal topics (schema.joint_label)
        self._tf: TfTree | None = None
        self._samples = 0
        self._end_time_s = 0.0
        self._chunks: _ChunkInternals | None = None  # chunks written here (None: by Writer.flush)
        self._bulk_chunks: _ChunkInternals | None = None  # the same, if messages are laid out in bulk too
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_checksum=True)  # one for every chunk
        self._complete_size = 0  # bytes up to the end of the last complete chunk (and its indexes)
        self._origin_ns = 0  # log time of simulation time 0 (RunInfo.start_time_ns)
        self._rows: np.ndarray | None = None  # (B, sample bytes) message records of B samples, kept between batches
        self._messages: list[tuple[int, int, int]] = []  # per message of a sample: channel, column, length

    bulk = True  # lay each batch's messages out at once with numpy (False: Writer.add_message per message)

    def open(self, info: RunInfo) -> None:
        """Write the header, the run's metadata and the URDF/sidecar attachments; register the topics."""
        try:
            with os_errors_as_fdo_pin_errors(self.path):
                self._start(info)
        except BaseException:  # nothing half-written: a log that could not start is removed
            self._discard()
            raise

    def _start(self, info: RunInfo) -> None:
        robot = info.robot
        self._joint_names = list(robot.joint_names)
        self._origin_ns = int(info.start_time_ns)
        self._file = open(self.path, "wb")
        writer = self._writer = Writer(self._file, chunk_size=_NO_AUTOMATIC_CHUNKS, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library=f"fdo-pin {__version__}")
        metadata = run_metadata(info)
        writer.add_metadata(RUN_METADATA, seal(encode_metadata(metadata)))
        for path in [robot.urdf_path] + ([robot.sidecar_path] if robot.sidecar_path else []):
            media_type = _MEDIA_TYPES.get(path.suffix, "text/plain")
            writer.add_attachment(path.stat().st_mtime_ns, 0, path.name, media_type, path.read_bytes())
        schemas = {name: writer.register_schema(name, SCHEMA_ENCODING, text.encode()) for name, text in (
            (JOINT_STATE_SCHEMA_NAME, JOINT_STATE_SCHEMA), (STRING_SCHEMA_NAME, STRING_SCHEMA),
            (TF_MESSAGE_SCHEMA_NAME, TF_MESSAGE_SCHEMA), (CLOCK_SCHEMA_NAME, CLOCK_SCHEMA),
            (FLOAT64_MULTI_ARRAY_SCHEMA_NAME, FLOAT64_MULTI_ARRAY_SCHEMA))}

        def channel(topic: str, schema: str, durability: str, depth: int, **metadata: str) -> None:
            self._channels[topic] = writer.register_channel(
                topic, MESSAGE_ENCODING, schemas[schema],
                {"offered_qos_profiles": offered_qos_profiles(durability, depth), **metadata})

        channel(ROBOT_DESCRIPTION_TOPIC, STRING_SCHEMA_NAME, LATCHED, 1)
        channel(TF_STATIC_TOPIC, TF_MESSAGE_SCHEMA_NAME, LATCHED, 1)
        channel(CLOCK_TOPIC, CLOCK_SCHEMA_NAME, VOLATILE, 1)
        channel(TF_TOPIC, TF_MESSAGE_SCHEMA_NAME, VOLATILE, 100)
        for topic in JOINT_STATE_TOPICS:
            channel(topic, JOINT_STATE_SCHEMA_NAME, VOLATILE, 10)
        self._topics = signal_topics(info.controller, metadata["diagnostics"])
        self._joint_label = joint_label(self._joint_names)
        for signal in self._topics:
            channel(signal.topic, FLOAT64_MULTI_ARRAY_SCHEMA_NAME, VOLATILE, 10, signal=signal.signal,
                    unit=signal.unit, label=signal.label, joints=self._joint_label)
        tf = self._tf = TfTree.of_robot(robot)
        start = np.full(1, self._origin_ns, dtype=np.int64)
        latched = [(ROBOT_DESCRIPTION_TOPIC, encode_string(robot.urdf_path.read_text(encoding="utf-8"))),
                   (TF_STATIC_TOPIC, encode_tf_messages(start, tf.static_parents,
                                                        tf.static_children, tf.static_translations[None],
                                                        tf.static_rotations[None])[0])]
        for sequence, (topic, message) in enumerate(latched):
            writer.add_message(self._channels[topic], self._origin_ns, message, self._origin_ns, sequence)
        writer.flush()
        self._complete_size = self._file.tell()
        self._chunks = _chunk_internals(writer)
        self._bulk_chunks = self._chunks if self.bulk else None

    def _encode(self, stamps: np.ndarray, signals: dict[str, np.ndarray], out: list[np.ndarray] | None
                ) -> list[np.ndarray]:
        """Every message of the samples (one (B, length) byte array per topic, one message a row), in
        the order of a sample's records: the clock, the joint states, the signals, the TF; written into
        ``out`` (arrays holding these messages already: only stamps and values are written) if given."""
        stamp_bytes = time_bytes(stamps)
        into = iter(out) if out is not None else itertools.repeat(None)
        encoded = [clock_rows(stamp_bytes, out=next(into))]
        for position, velocity, effort in JOINT_STATE_TOPICS.values():
            encoded.append(joint_state_rows(stamp_bytes, self._joint_names, signals[position], signals[velocity],
                                            None if effort is None else signals[effort],
                                            out=next(into)))
        for signal in self._topics:
            encoded.append(float64_multi_array_rows(self._joint_label, topic_values(signals, signal.signal),
                                                    out=next(into)))
        translations, rotations = self._tf.moving(signals["q"])
        encoded.append(tf_message_rows(stamp_bytes, self._tf.parents, self._tf.children, translations, rotations,
                                       out=next(into)))
        return encoded

    def _sample_rows(self, count: int, signals: dict[str, np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        """(count, sample bytes) rows of message records, the constant bytes in place (kept from the
        last batch, or laid out here from one sample of zeros), and each topic's message bytes in them."""
        if self._rows is None or self._rows.shape[0] < count:
            channels = [self._channels[topic] for topic in (
                CLOCK_TOPIC, *JOINT_STATE_TOPICS, *(signal.topic for signal in self._topics), TF_TOPIC)]
            zeros = {name: np.zeros((1, values.shape[1])) for name, values in signals.items()}
            records, self._messages, column = [], [], 0
            for channel, message in zip(channels, self._encode(np.zeros(1, dtype=np.int64), zeros, None)):
                length = message.shape[1]
                records += [struct.pack("<BQH", Opcode.MESSAGE, _MESSAGE_HEADER - 9 + length, channel),
                            bytes(_MESSAGE_HEADER - 11), message.tobytes()]
                self._messages.append((channel, column, length))
                column += _MESSAGE_HEADER + length
            self._rows = np.tile(np.frombuffer(b"".join(records), dtype=np.uint8), (count, 1))
        rows = self._rows[:count]
        return rows, [rows[:, column + _MESSAGE_HEADER : column + _MESSAGE_HEADER + length]
                      for _, column, length in self._messages]

    def write_batch(self, batch: SampleBatch) -> None:
        """Encode the batch in bulk and write it as one chunk (and its message indexes), flushed to the OS."""
        stamps = batch.stamps_ns + self._origin_ns
        rows, messages = self._sample_rows(batch.size, batch.signals)
        self._encode(stamps, batch.signals, messages)
        writer, chunks = self._writer, self._chunks
        with os_errors_as_fdo_pin_errors(self.path):
            indexes = None
            if self._bulk_chunks and not self._bulk_chunks.builder.count:
                indexes = _bulk_records(self._bulk_chunks.statistics, stamps, batch.first_index, rows, self._messages)
            if indexes is not None:
                self._write_chunk(rows, int(stamps.min()), int(stamps.max()), indexes)
            else:
                for row, stamp in enumerate(stamps.tolist()):
                    sequence = batch.first_index + row
                    for (channel, _, _), encoded in zip(self._messages, messages):
                        writer.add_message(channel, stamp, encoded[row].tobytes(), stamp, sequence)
                if chunks is None:
                    writer.flush()  # the chunk (compressed, CRC, chunk index) and its message indexes
                else:
                    builder = chunks.builder
                    self._write_chunk(builder.end(), builder.message_start_time, builder.message_end_time,
                                      [(channel, _record_bytes(index)) for channel, index in
                                       builder.message_indices.items()])
                    builder.reset()
        self._complete_size = self._file.tell()
        self._samples += batch.size
        self._end_time_s = float(batch.stamps_ns[-1]) / 1e9

    def _write_chunk(self, records: Any, start_ns: int, end_ns: int, indexes: list[tuple[int, bytes]]) -> None:
        """Write one chunk record of ``records`` (a buffer of message records, log times ``start_ns`` to
        ``end_ns``) compressed by zstd at :data:`ZSTD_LEVEL` with the frame's checksum (no CRC: see
        :data:`_NO_CRC`), then its message ``indexes`` ((channel, MessageIndex record) each), as
        ``Writer.flush`` would, without copying the records; enter its chunk index and count it in
        the summary; flush the file to the OS."""
        chunks, file = self._chunks, self._file
        size = memoryview(records).nbytes
        compressed = self._compressor.compress(records)
        header = _CHUNK_HEADER.pack(Opcode.CHUNK, _CHUNK_HEADER.size - 9 + len(compressed), start_ns, end_ns, size,
                                    _NO_CRC, len(_ZSTD), _ZSTD, len(compressed))
        chunk_start = file.tell()
        file.write(header)
        file.write(compressed)
        index_start = file.tell()
        offsets, position = {}, index_start
        for channel, record in indexes:
            offsets[channel] = position
            position += len(record)
        file.write(b"".join(record for _, record in indexes))
        chunks.chunk_indexes.append(ChunkIndex(
            message_start_time=start_ns, message_end_time=end_ns, chunk_start_offset=chunk_start,
            chunk_length=index_start - chunk_start, message_index_offsets=offsets,
            message_index_length=position - index_start, compression=_ZSTD.decode(),
            compressed_size=len(compressed), uncompressed_size=size))
        chunks.statistics.chunk_count += 1
        file.flush()

    def close(self, status: str) -> None:
        """Write the status record, the summary section and the footer; close the file."""
        if self._file is None:
            return
        try:
            with os_errors_as_fdo_pin_errors(self.path):
                self._writer.add_metadata(STATUS_METADATA, self._status_record(status))
                self._writer.finish()
        finally:
            self._file.close()
            self._file = None

    def _status_record(self, status: str) -> dict[str, str]:
        return seal(encode_metadata({"status": status, "samples": self._samples, "end_time_s": self._end_time_s}))

    def salvage(self, status: str) -> bool:
        """After a failed write: close the file, cut it back to its last complete chunk and end it there
        with the status record and a footer (no summary section; a valid MCAP). ``False`` when even
        that does not fit: the file then ends at its last complete chunk (read as truncated)."""
        if self._file is not None:
            with contextlib.suppress(OSError):  # what is still buffered cannot be written either
                self._file.close()
            self._file = None
        os.truncate(self.path, self._complete_size)
        ending = RecordBuilder()
        Metadata(STATUS_METADATA, self._status_record(status)).write(ending)
        DataEnd(0).write(ending)
        Footer(0, 0, 0).write(ending)
        try:
            with open(self.path, "ab") as tail:
                tail.write(ending.end() + MCAP0_MAGIC)
        except OSError:
            os.truncate(self.path, self._complete_size)
            return False
        return True

    def _discard(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self.path.unlink(missing_ok=True)


class _ChunkInternals(NamedTuple):
    """The parts of an ``mcap`` :class:`~mcap.writer.Writer` that :meth:`McapWriter._write_chunk` works with."""

    builder: Any  # mcap._chunk_builder.ChunkBuilder: the chunk in progress (schema, channel, message records)
    statistics: Statistics
    chunk_indexes: list[ChunkIndex]  # the summary's, one per chunk written


def _chunk_internals(writer: Writer) -> _ChunkInternals | None:
    """The writer's chunk builder, statistics and chunk indexes if they are what
    :meth:`McapWriter._write_chunk` and :func:`_bulk_records` expect, else ``None`` (chunks are then
    finished by ``Writer.flush``, messages added one by one).

    ``Writer.add_message`` costs ~4-5 µs per message (Python record building), more than the
    simulation's own step at 1 kHz with 9 topics, and ``Writer.flush`` copies a chunk's bytes four
    times around a fresh zstd context at level 3; fdo-pin lays the records out in bulk and writes the
    chunk record, its index and its message indexes itself, as the writer would, and leaves the
    summary to the writer.
    """
    builder = getattr(writer, "_Writer__chunk_builder", None)
    statistics = getattr(writer, "_Writer__statistics", None)
    chunk_indexes = getattr(writer, "_Writer__chunk_indices", None)
    if ChunkBuilder is None or type(builder) is not ChunkBuilder or not isinstance(statistics, Statistics) or (
            not isinstance(chunk_indexes, list)):
        return None
    needed = ("record_writer", "message_indices", "num_messages", "message_start_time", "message_end_time", "reset")
    if not all(hasattr(builder, name) for name in needed) or not hasattr(builder.record_writer, "count"):
        return None
    return _ChunkInternals(builder, statistics, chunk_indexes)


def _record_bytes(record: Any) -> bytes:
    """An ``mcap.records`` record as ``Writer`` writes it."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _bulk_records(statistics: Statistics, stamps: np.ndarray, first_index: int, rows: np.ndarray,
                  messages: Sequence[tuple[int, int, int]]) -> list[tuple[int, bytes]] | None:
    """Complete one batch's message records in ``rows`` and count them in ``statistics``, as
    ``add_message`` would; return the chunk's message index records, (channel, record bytes) each.

    ``rows`` (B, sample bytes) holds row by row (sample order, so log time order) each sample's
    message records, laid out as ``messages`` says, (channel, column, message length) per record:
    opcode, record length and channel in place, the message after the header; the sequence and
    both times are written here. ``None`` (nothing done) if the batch does not fit this layout (a
    time or sequence out of the u64/u32 range).
    """
    count = stamps.size
    stamps = np.asarray(stamps, dtype=np.int64)
    if count == 0 or stamps.min() < 0 or first_index < 0 or first_index + count > 2**32:
        return None

    stamp_bytes = stamps.astype("<u8").view(np.uint8).reshape(count, 8)
    sequence_bytes = np.arange(first_index, first_index + count, dtype="<u4").view(np.uint8).reshape(count, 4)
    row_offsets = rows.shape[1] * np.arange(count, dtype=np.uint64)
    entries = np.empty((count, 2), dtype="<u8")  # a message index's (log time, offset in the chunk) pairs
    entries[:, 0] = stamps
    indexes = []
    for channel, column, _ in messages:
        record = rows[:, column : column + _MESSAGE_HEADER]
        record[:, 11:15] = sequence_bytes
        record[:, 15:23] = stamp_bytes  # log time
        record[:, 23:31] = stamp_bytes  # publish time
        entries[:, 1] = row_offsets + np.uint64(column)
        indexes.append((channel, struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + entries.nbytes, channel,
                                             entries.nbytes) + entries.tobytes()))

    start, end = int(stamps.min()), int(stamps.max())
    if statistics.message_count == 0:
        statistics.message_start_time = start
    else:
        statistics.message_start_time = min(start, statistics.message_start_time)
    statistics.message_end_time = max(end, statistics.message_end_time)
    for channel, _, _ in messages:
        statistics.channel_message_counts[channel] += count
    statistics.message_count += count * len(messages)
    return indexes


@contextlib.contextmanager
def os_errors_as_fdo_pin_errors(path: Path) -> Iterator[None]:
    """Turn an OSError while writing ``path`` (disk full, permission) into the one-line FdoPinError."""
    try:
        yield
    except OSError as error:
        raise FdoPinError(path, f"cannot write the run log ({error.strerror or error})") from None
