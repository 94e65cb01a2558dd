"""The record of a run: one MCAP file of ROS 2 CDR messages, written as the simulation goes.

Layout (see :mod:`fdo_pin.runlog.schema` for the topics and metadata):

1. header (profile ``ros2``), the :data:`~fdo_pin.runlog.schema.RUN_METADATA` record, the URDF and its
   sidecar as attachments; flushed to the OS before the first sample;
2. one zstd-compressed chunk per :class:`~fdo_pin.runlog.batching.SampleBatch` (0.25 s of samples;
   messages interleaved in time order, log time = publish time = header stamp = simulation time in
   ns, sequence = sample index), each followed by its message indexes and flushed to the OS, so a
   killed process leaves every finished chunk readable;
3. at the end (also after Ctrl-C or an error) the :data:`~fdo_pin.runlog.schema.STATUS_METADATA`
   record, then the summary section (schemas, channels, statistics, chunk/attachment/metadata
   indexes) and the footer.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING

from mcap.writer import CompressionType, Writer

from .. import __version__
from ..errors import FdoPinError
from .batching import SampleBatch
from .cdr import (
    FLOAT64_MULTI_ARRAY_SCHEMA,
    FLOAT64_MULTI_ARRAY_SCHEMA_NAME,
    JOINT_STATE_SCHEMA,
    JOINT_STATE_SCHEMA_NAME,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    encode_float64_multi_arrays,
    encode_joint_states,
)
from .schema import (
    ARRAY_TOPICS,
    JOINT_STATE_TOPICS,
    RUN_METADATA,
    STATUS_METADATA,
    encode_metadata,
    run_metadata,
    topic_values,
)

if TYPE_CHECKING:
    from ..simulate import RunInfo

_NO_AUTOMATIC_CHUNKS = 2**62  # chunks end where batches end (Writer.flush), never inside one
_MEDIA_TYPES = {".urdf": "application/xml", ".xml": "application/xml", ".toml": "application/toml"}


class McapWriter:
    """Writes one run's MCAP file at ``path`` (a :class:`~fdo_pin.runlog.batching.BatchWriter`)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._joint_names: list[str] = []
        self._samples = 0
        self._end_time_s = 0.0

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
        self._file = open(self.path, "wb")
        writer = self._writer = Writer(self._file, chunk_size=_NO_AUTOMATIC_CHUNKS, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library=f"fdo-pin {__version__}")
        writer.add_metadata(RUN_METADATA, encode_metadata(run_metadata(info)))
        for path in [robot.urdf_path] + ([robot.sidecar_path] if robot.sidecar_path else []):
            media_type = _MEDIA_TYPES.get(path.suffix, "text/plain")
            writer.add_attachment(path.stat().st_mtime_ns, 0, path.name, media_type, path.read_bytes())
        joint_state = writer.register_schema(JOINT_STATE_SCHEMA_NAME, SCHEMA_ENCODING, JOINT_STATE_SCHEMA.encode())
        multi_array = writer.register_schema(
            FLOAT64_MULTI_ARRAY_SCHEMA_NAME, SCHEMA_ENCODING, FLOAT64_MULTI_ARRAY_SCHEMA.encode()
        )
        for topic in JOINT_STATE_TOPICS:
            self._channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, joint_state)
        for array in ARRAY_TOPICS:
            self._channels[array.topic] = writer.register_channel(
                array.topic, MESSAGE_ENCODING, multi_array, {"signal": array.signal, "unit": array.unit}
            )
        writer.flush()

    def write_batch(self, batch: SampleBatch) -> None:
        """Encode the batch in bulk and write it as one chunk, flushed to the OS."""
        stamps, signals = batch.stamps_ns, batch.signals
        encoded: list[tuple[int, list[bytes]]] = []
        for topic, (position, velocity, effort) in JOINT_STATE_TOPICS.items():
            messages = encode_joint_states(stamps, self._joint_names, signals[position], signals[velocity],
                                           None if effort is None else signals[effort])
            encoded.append((self._channels[topic], messages))
        for array in ARRAY_TOPICS:
            messages = encode_float64_multi_arrays(topic_values(signals, array.signal), self._joint_names)
            encoded.append((self._channels[array.topic], messages))
        writer = self._writer
        with os_errors_as_fdo_pin_errors(self.path):
            for row, stamp in enumerate(stamps.tolist()):
                sequence = batch.first_index + row
                for channel, messages in encoded:
                    writer.add_message(channel, stamp, messages[row], stamp, sequence)
            writer.flush()
        self._samples += batch.size
        self._end_time_s = float(stamps[-1]) / 1e9

    def close(self, status: str) -> None:
        """Write the status record, the summary section and the footer; close the file."""
        if self._file is None:
            return
        try:
            with os_errors_as_fdo_pin_errors(self.path):
                self._writer.add_metadata(STATUS_METADATA, encode_metadata({
                    "status": status, "samples": self._samples, "end_time_s": self._end_time_s,
                }))
                self._writer.finish()
        finally:
            self._file.close()
            self._file = None

    def _discard(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self.path.unlink(missing_ok=True)


@contextlib.contextmanager
def os_errors_as_fdo_pin_errors(path: Path) -> Iterator[None]:
    """Turn an OSError while writing ``path`` (disk full, permission) into the one-line FdoPinError."""
    try:
        yield
    except OSError as error:
        raise FdoPinError(path, f"cannot write the run log ({error.strerror or error})") from None
