"""Atomic output: all or nothing, with ordinary file permissions."""

import os

import pytest

from bracemj.atomic import atomic_path, atomic_write_text


def test_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_mode_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    os.umask(old)
    target = tmp_path / "a.txt"
    atomic_write_text(target, "x")
    assert os.stat(target).st_mode & 0o777 == 0o666 & ~old
