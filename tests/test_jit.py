"""The package's numba cache: one stamp over every compiled source, and the notice of a compile
(bracemj.core.jit)."""

from __future__ import annotations

import hashlib
import types
import warnings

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


class _Dispatcher:
    """What compile_notice reads of a numba dispatcher: its cache misses by signature."""

    def __init__(self) -> None:
        self.stats = types.SimpleNamespace(cache_misses={})


def test_a_compile_is_announced_once_with_what_and_how_long_and_a_cache_load_is_silent():
    law, fold = _Dispatcher(), _Dispatcher()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with jit.compile_notice(law, fold, what="the control law"):
            pass                                           # loaded from the cache: no miss
        with jit.compile_notice(law, fold, what="the control law"):
            fold.stats.cache_misses["sig"] = 1             # one of them compiled
    assert len(caught) == 1 and issubclass(caught[0].category, jit.CompileNotice)
    notice = caught[0].message
    assert notice.what == "the control law" and 0.0 <= notice.seconds < 60.0
    assert str(notice).startswith("compiled the control law in ") and str(notice).endswith(" s (once: numba "
                                                                                          "caches it on disk)")


def test_the_cli_says_every_compile_in_one_line():
    notices = [jit.CompileNotice("the control law", 15.54), jit.CompileNotice("the summary's block fold", 1.46)]
    assert jit.CompileNotice.combined(notices) == ("compiled the control law in 15.5 s and the summary's block fold "
                                                   "in 1.5 s (once: numba caches them on disk)")
    one = jit.CompileNotice.combined(notices[:1])
    assert one == "compiled the control law in 15.5 s (once: numba caches it on disk)"
