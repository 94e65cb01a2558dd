"""Reading the TOML files fdo-pin takes (sidecars, ``--config``): sections of tables, checked once."""

from __future__ import annotations

import sys
from collections.abc import Collection
from pathlib import Path

from .errors import FdoPinError
from .files import read_regular_file

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

MAX_BYTES = 1 << 20  # a sidecar or config is a few hundred bytes; refuse anything past 1 MiB


def read_tables(path: Path, sections: Collection[str]) -> dict[str, dict]:
    """``section -> table`` of the TOML file ``path``; every top-level key must be one of ``sections``
    and hold a table. A path that is not a readable regular file, or not UTF-8 TOML, is refused in
    one line naming it."""
    data = read_regular_file(path, MAX_BYTES, "a sidecar or config")
    try:
        document = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise FdoPinError(path, f"not valid TOML ({error})") from None
    unknown = sorted(set(document) - set(sections))
    if unknown:
        raise FdoPinError(path, f"unknown section(s) {unknown}; expected {sorted(sections)}")
    for section, table in document.items():
        if not isinstance(table, dict):
            raise FdoPinError(path, f"[{section}] must be a table")
    return document
