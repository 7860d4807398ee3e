"""numba's options for the package's compiled code, and an on-disk cache keyed by ALL its compiled sources.

numba caches a compiled function under the stamp of the one file that defines it, but the
cached machine code holds every compiled function it calls, from other files too (the law's
entry point :func:`bracemj.engine.block.run_block` holds :mod:`bracemj.law.compiled`,
:mod:`bracemj.law.kernels`, ...). After an edit of a callee's file (a ``git pull`` in an
editable install, a change to the law) numba would load the old code. Importing this module
puts two cache locators first in numba's list (its ``CacheImpl._locator_classes``, numba
0.6x's internals: the version-sensitive part is here) that do what numba's in-tree and
``NUMBA_CACHE_DIR`` locators do, for this package's files only, with one stamp for all of
them: the SHA-256 of every module of the package that mentions numba (:func:`sources_stamp`).
Any edit of compiled code then recompiles everything on first use, once.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

from numba.core import caching

#: The options of every compiled function of the package.
JIT_OPTIONS = {"cache": True, "error_model": "numpy", "nogil": True}

#: The package's folder (the files whose compiled functions take the common stamp).
PACKAGE_DIR = Path(__file__).resolve().parent.parent


def sources_stamp(root: Path) -> str:
    """SHA-256 [hex] of the paths and contents of the ``*.py`` files under ``root`` that mention numba."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"numba" in text:
            digest.update(path.relative_to(root).as_posix().encode() + b"\0" + text + b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def _package_stamp() -> str:
    """:func:`sources_stamp` of the package, once per process."""
    return sources_stamp(PACKAGE_DIR)


def _ours(py_file: str) -> bool:
    """Whether ``py_file`` is one of the package's own modules."""
    return Path(py_file).resolve().is_relative_to(PACKAGE_DIR)


class _Stamped:
    """Mixin: the package's files only, under the stamp of all its compiled sources."""

    @classmethod
    def from_function(cls, py_func, py_file):  # numba's locator protocol
        return super().from_function(py_func, py_file) if _ours(py_file) else None

    def get_source_stamp(self) -> str:
        return _package_stamp()


class PackageCacheDirLocator(_Stamped, caching.UserProvidedCacheLocator):
    """numba's ``NUMBA_CACHE_DIR`` locator with the package's stamp (active where that is set)."""


class PackageInTreeLocator(_Stamped, caching.InTreeCacheLocator):
    """numba's ``__pycache__`` locator with the package's stamp."""


class CompileNotice(UserWarning):
    """Compiled code was compiled in this process (once per installation: numba caches it).

    Args:
        what: What was compiled ("the control law").
        seconds: How long it took [s].
    """

    def __init__(self, what: str, seconds: float) -> None:
        super().__init__(f"compiled {what} in {seconds:.1f} s (once: numba caches it on disk)")
        self.what, self.seconds = what, seconds

    @staticmethod
    def combined(notices: Sequence[CompileNotice]) -> str:
        """One line for several notices: "compiled A in 1.0 s and B in 2.0 s (once: ...)"."""
        parts = " and ".join(f"{n.what} in {n.seconds:.1f} s" for n in notices)
        return f"compiled {parts} (once: numba caches {'them' if len(notices) > 1 else 'it'} on disk)"


@contextlib.contextmanager
def compile_notice(*dispatchers, what: str) -> Iterator[None]:
    """Warn with a :class:`CompileNotice` naming ``what`` and the seconds it took when the block
    compiled any of ``dispatchers`` (a numba cache miss), and stay silent when they loaded from
    the cache."""
    def misses() -> int:
        return sum(n for d in dispatchers for n in d.stats.cache_misses.values())

    before = misses()
    start = time.perf_counter()
    yield
    if misses() > before:
        warnings.warn(CompileNotice(what, time.perf_counter() - start), stacklevel=3)


def _register() -> None:
    """Put the package's locators first in numba's list (once)."""
    classes = caching.CacheImpl._locator_classes
    for cls in (PackageInTreeLocator, PackageCacheDirLocator):   # the latter ends first, as numba's order
        if cls not in classes:
            classes.insert(0, cls)


_register()
