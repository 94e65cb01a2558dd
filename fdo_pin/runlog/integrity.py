"""A checksum on each fdo-pin metadata record of a run log, so that a flipped bit cannot change a report.

MCAP's CRCs (the zstd frame's checksum for a sample chunk) cover chunks, attachments and the summary
section, not metadata records; yet
``fdo_pin.run`` holds what ``report`` computes with (dt, rms_start, rms_samples, edges) and
``fdo_pin.status`` says whether the run completed. :func:`seal` adds the key :data:`CHECKSUM_KEY`:
the SHA-256 of the record's other keys and values (sorted, as JSON), itself a JSON string like every
metadata value. :func:`verified_metadata`
checks it when a log is read: a mismatch, or a value that is not JSON, refuses the log in one line;
a record without the key (a log written before fdo-pin sealed them) is read, and the reader notes it.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import FdoPinError
from .schema import decode_metadata, sha256_hex

CHECKSUM_KEY = "fdo_pin_sha256"


def _digest(strings: dict[str, str]) -> str:
    return json.dumps(sha256_hex(json.dumps(sorted(strings.items())).encode("utf-8")))


def seal(strings: dict[str, str]) -> dict[str, str]:
    """The metadata strings of one record with their checksum added (:data:`CHECKSUM_KEY`)."""
    return {**strings, CHECKSUM_KEY: _digest(strings)}


def verified_metadata(strings: dict[str, str], name: str, path: Path) -> tuple[dict[str, object], bool]:
    """``(values, sealed)``: the decoded values of the metadata record ``name`` of the log ``path``,
    and whether it had a checksum (then verified).

    Raises :class:`~fdo_pin.errors.FdoPinError` when the checksum does not match or a value is not
    JSON (the file is corrupted).
    """
    body = {key: value for key, value in strings.items() if key != CHECKSUM_KEY}
    sealed = CHECKSUM_KEY in strings
    if sealed and strings[CHECKSUM_KEY] != _digest(body):
        raise FdoPinError(path, f"metadata {name!r} fails its SHA-256 check: the file is corrupted, and its "
                                "figures would be computed with wrong settings")
    try:
        return decode_metadata(body), sealed
    except ValueError as error:
        raise FdoPinError(path, f"metadata {name!r} is not valid JSON ({error}): the file is corrupted") from None
