"""Atomic output: all or nothing, with ordinary file permissions."""

import os

import pytest

from bracemj.atomic import atomic_path, atomic_write_bytes, atomic_write_text


def test_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "text, not bytes")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_success_replaces_the_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")
    atomic_write_text(target, "new")
    assert target.read_text() == "new" and os.listdir(tmp_path) == ["out.txt"]


def test_mode_is_that_of_an_ordinary_open(tmp_path):
    """The renamed file gets the mode open() would give (0666 less the umask), not mkstemp's 0600."""
    plain = tmp_path / "plain.txt"
    with open(plain, "w") as fh:
        fh.write("x")
    target = tmp_path / "a.txt"
    atomic_write_text(target, "x")
    assert os.stat(target).st_mode & 0o777 == os.stat(plain).st_mode & 0o777
