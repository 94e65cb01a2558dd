"""Opening given files as regular files only (reads capped), and probing a folder before writing into it."""

from __future__ import annotations

import os
import socket

import pytest

from fdo_pin.errors import FdoPinError
from fdo_pin.files import open_regular_file, probe_folder, read_regular_file


def problem(path) -> str:
    with pytest.raises(FdoPinError) as error:
        open_regular_file(path)
    assert error.value.source == str(path)
    return error.value.problem


def test_a_regular_file_is_read_up_to_its_cap_and_refused_past_it(tmp_path):
    path = tmp_path / "robot.urdf"
    path.write_bytes(b"x" * 2048)
    assert read_regular_file(path, 2048, "a URDF") == b"x" * 2048
    with pytest.raises(FdoPinError) as error:
        read_regular_file(path, 2047, "a URDF")
    assert str(error.value) == f"{path}: is larger than {2047 / 2**20:g} MiB, more than a URDF fdo-pin reads"


def test_paths_that_are_not_regular_files_are_named_by_kind(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert problem(fifo) == "is a FIFO, not a regular file"  # opened without blocking: no writer needed
    assert problem(tmp_path) == "is a directory, not a regular file"
    assert problem(tmp_path / "missing") == "no such file"
    if os.path.exists("/dev/null"):
        assert problem("/dev/null") == "is a character device, not a regular file"
    with socket.socket(socket.AF_UNIX) as server:
        address = tmp_path / "s"
        server.bind(str(address))
        assert problem(address).startswith("cannot be read (")  # a socket cannot be open()ed


def test_the_probe_leaves_the_folder_as_it_was_and_reports_one_it_cannot_write(tmp_path):
    (tmp_path / "kept").write_text("x")
    probe_folder(tmp_path)
    probe_folder(tmp_path, make_folder=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]
    with pytest.raises(OSError):
        probe_folder(tmp_path / "missing")
