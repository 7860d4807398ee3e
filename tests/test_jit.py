"""The package's numba cache: one stamp over every compiled source (bracemj.core.jit)."""

from __future__ import annotations

import hashlib

from bracemj.core import jit
from bracemj.engine import block
from bracemj.law import kernels


def test_stamp_changes_with_any_compiled_source_and_only_with_those(tmp_path):
    """The stamp is the SHA-256 of the sorted (path, content) pairs of the files that mention numba:
    an edit of a callee's file changes it (numba's own stamp, of the caller's file, would not), an
    edit of a file without compiled code does not."""
    (tmp_path / "sub").mkdir()
    caller, callee, plain = tmp_path / "a.py", tmp_path / "sub" / "b.py", tmp_path / "c.py"
    caller.write_text("import numba\n")
    callee.write_text("import numba\nx = 1\n")
    plain.write_text("y = 1\n")
    want = hashlib.sha256(b"a.py\0import numba\n\0" + b"sub/b.py\0import numba\nx = 1\n\0").hexdigest()
    assert jit.sources_stamp(tmp_path) == want
    plain.write_text("y = 2\n")
    assert jit.sources_stamp(tmp_path) == want
    callee.write_text("import numba\nx = 2\n")
    assert jit.sources_stamp(tmp_path) != want


def test_package_functions_are_cached_under_the_package_stamp():
    """The law's entry point and a kernel take the package's locator and its stamp, not their file's."""
    stamp = jit.sources_stamp(jit.PACKAGE_DIR)
    for dispatcher in (block.run_block, kernels.force_law):
        locator = dispatcher._cache._impl.locator
        assert isinstance(locator, (jit.PackageInTreeLocator, jit.PackageCacheDirLocator))
        assert locator.get_source_stamp() == stamp
