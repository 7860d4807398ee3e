"""The result cache of sweeps: one JSON file per finished run, written atomically.

A run is identified by a key: the SHA-256 of its case (``Case.to_dict()``, every input), the
SHA-256 of its compiled model's XML and the bracemj version. The entry ``<key>.json`` holds that identity,
the run's summary and a checksum of both. An entry is trusted only if it parses, its format
is this module's, its identity hashes to its file name and to the key asked for, and the
checksum matches; anything else (a truncated file, an edited summary, a file copied from
another case, model or version) is "rejected" and the run is recomputed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from bracemj import __version__
from bracemj.atomic import atomic_write_text
from bracemj.core.case import Case

#: Format tag of an entry; a change of layout changes it, and old entries are then rejected.
ENTRY_FORMAT = "bracemj-result-3"
#: Identities kept (a sweep asks for each run's twice: its key, then its entry).
_IDENTITY_CACHE_SIZE = 4096


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@functools.lru_cache(maxsize=_IDENTITY_CACHE_SIZE)
def _identity_text(case: Case, model_sha256: str) -> str:
    """The canonical JSON of a run's identity, what a cached result depends on: the case, the
    model XML hash and the bracemj version (``Case.to_dict`` costs about 0.3 ms a case)."""
    return _canonical({"case": case.to_dict(), "model_sha256": model_sha256, "bracemj": __version__})


def result_key(case: Case, *, model_sha256: str) -> str:
    """The cache key of a run: SHA-256 (hex) of its identity's canonical JSON."""
    return _sha256(_identity_text(case, model_sha256))


def _checksum(identity_text: str, summary: dict[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of ``{"identity": ..., "summary": summary}``, given the
    identity's canonical JSON (its keys sort first, and a canonical text nests as it is)."""
    return _sha256(f'{{"identity":{identity_text},"summary":{_canonical(summary)}}}')


class ResultCache:
    """A folder of cached run summaries.

    Attributes:
        root: The folder (created on first write).
        rejected: Keys whose entries were present but not trusted, in the order met.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.rejected: list[str] = []

    def path(self, key: str) -> Path:
        """The entry file of a key."""
        return self.root / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The cached summary of ``key``, or None if absent or not trustworthy (then recorded in
        :attr:`rejected`)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            entry = json.loads(path.read_text(encoding="utf-8"))
            ident_text, summary = _canonical(entry["identity"]), entry["summary"]
            valid = (
                entry.get("format") == ENTRY_FORMAT
                and entry.get("key") == key
                and _sha256(ident_text) == key
                and entry.get("checksum") == _checksum(ident_text, summary)
            )
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            valid = False
        if not valid:
            self.rejected.append(key)
            return None
        return summary

    def put(self, key: str, *, case: Case, model_sha256: str, summary: dict[str, Any]) -> Path:
        """Store a finished run's summary (``RunSummary.to_dict()``) under its key, atomically.

        Raises:
            ValueError: ``key`` is not the key of ``case`` and ``model_sha256``.
        """
        ident_text = _identity_text(case, model_sha256)
        if _sha256(ident_text) != key:
            raise ValueError(f"cache key {key} does not belong to this case and model")
        entry = {
            "format": ENTRY_FORMAT,
            "key": key,
            "identity": json.loads(ident_text),
            "summary": summary,
            "checksum": _checksum(ident_text, summary),
        }
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.path(key)
        # (no indent: json's C encoder; with one, its pure-Python encoder takes 0.5 ms an entry)
        atomic_write_text(path, json.dumps(entry, allow_nan=True) + "\n")
        return path
