"""Reading a sidecar or config TOML: sections of tables, refused in one line naming the file."""

from __future__ import annotations

import pytest

from fdo_pin.errors import FdoPinError
from fdo_pin.tomlfile import MAX_BYTES, read_tables


def refused(path, sections=("joints", "lock")) -> str:
    with pytest.raises(FdoPinError) as error:
        read_tables(path, sections)
    assert error.value.source == str(path)
    return error.value.problem


def test_the_sections_come_back_as_tables(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text('[joints]\narmature = [1.0, 2.5]\n[lock]\nfinger = 0.25\n')
    assert read_tables(path, {"joints", "lock", "world"}) == {"joints": {"armature": [1.0, 2.5]},
                                                             "lock": {"finger": 0.25}}
    path.write_text("")
    assert read_tables(path, {"joints"}) == {}  # an empty file: no section


def test_an_unknown_section_is_named_with_the_ones_expected(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text("[joints]\n[joint]\n[world]\n")
    assert refused(path) == "unknown section(s) ['joint', 'world']; expected ['joints', 'lock']"


def test_a_top_level_key_that_is_not_a_table_is_refused(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text("lock = 3\n")
    assert refused(path) == "[lock] must be a table"


@pytest.mark.parametrize("data", [b"[joints\n", b"[joints]\narmature = \n", b"[joints]\nx = '\xff'\n"])
def test_text_that_is_not_utf8_toml_is_refused(tmp_path, data):
    path = tmp_path / "arm.toml"
    path.write_bytes(data)
    assert refused(path).startswith("not valid TOML (")


def test_a_file_past_one_mebibyte_is_refused_and_one_at_it_is_read(tmp_path):
    path = tmp_path / "arm.toml"
    comment = b"#" * (MAX_BYTES - 1) + b"\n"  # exactly 2**20 bytes
    path.write_bytes(comment)
    assert MAX_BYTES == 2**20 and read_tables(path, {"joints"}) == {}
    path.write_bytes(comment + b"\n")
    assert refused(path) == "is larger than 1 MiB, more than a sidecar or config fdo-pin reads"


def test_a_folder_or_a_missing_file_is_refused(tmp_path):
    assert refused(tmp_path) == "is a directory, not a regular file"
    assert refused(tmp_path / "missing.toml") == "no such file"
