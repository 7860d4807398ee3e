"""The result cache's entries: their layout, checked here against its description (hashes
computed with hashlib and json directly), and the checks of ``put`` and ``get``."""

from __future__ import annotations

import hashlib
import json

import pytest

from bracemj import __version__
from bracemj.core.case import paper_case
from bracemj.studies.cache import ENTRY_FORMAT, ResultCache, result_key

#: A model XML hash (any 64 hex digits: the cache only hashes it with the case).
SHA = "ab" * 32
#: A summary with nested lists and dicts, non-ASCII text and keys out of sorted order.
SUMMARY = {"status": "ok", "energy_J": 1931.1434828750066, "braces": [{"site": "elbow", "force_N": 30.0}],
           "note": "f_nd \u2265 0", "diverged_s": None, "a_last_key": [1, 2.5, True]}


def _sha256_of_canonical(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@pytest.mark.parametrize("case", [paper_case(), paper_case().replace(load_kg=0.4).replace_brace(0, force_N=12.5),
                                  paper_case().replace(braces=())])
def test_an_entry_is_the_documented_layout(tmp_path, case):
    """``<key>.json`` is one line of JSON: format, key, identity (the case's dict, the model hash and
    the bracemj version), the summary and the SHA-256 of the canonical identity and summary; the key
    is the SHA-256 of the canonical identity, and ``get`` gives the summary back."""
    cache = ResultCache(tmp_path / "cache")
    key = result_key(case, model_sha256=SHA)
    path = cache.put(key, case=case, model_sha256=SHA, summary=SUMMARY)
    assert path == tmp_path / "cache" / f"{key}.json"
    text = path.read_text(encoding="utf-8")
    entry = json.loads(text)
    assert text == json.dumps(entry) + "\n"
    assert list(entry) == ["format", "key", "identity", "summary", "checksum"]
    identity = {"case": json.loads(json.dumps(case.to_dict())), "model_sha256": SHA, "bracemj": __version__}
    assert entry["format"] == ENTRY_FORMAT and entry["identity"] == identity and entry["summary"] == SUMMARY
    assert key == entry["key"] == _sha256_of_canonical(identity)
    assert entry["checksum"] == _sha256_of_canonical({"identity": identity, "summary": SUMMARY})
    assert cache.get(key) == SUMMARY and cache.rejected == []


def test_put_refuses_a_key_of_another_case_or_model(tmp_path):
    """A key that is not the case's and model's raises ValueError and writes nothing."""
    case, other = paper_case(), paper_case().replace(load_kg=0.2)
    cache = ResultCache(tmp_path / "cache")
    for wrong in (result_key(other, model_sha256=SHA), result_key(case, model_sha256="cd" * 32), "0" * 64):
        with pytest.raises(ValueError, match="does not belong to this case and model"):
            cache.put(wrong, case=case, model_sha256=SHA, summary=SUMMARY)
    assert not (tmp_path / "cache").exists()


def test_get_rejects_an_edited_checksum_or_identity(tmp_path):
    """An entry whose checksum does not match, or whose identity no longer hashes to its key
    (checksum made to match), is rejected and recorded."""
    case = paper_case()
    cache = ResultCache(tmp_path / "cache")
    key = result_key(case, model_sha256=SHA)
    path = cache.put(key, case=case, model_sha256=SHA, summary=SUMMARY)
    entry = json.loads(path.read_text(encoding="utf-8"))
    path.write_text(json.dumps({**entry, "checksum": "0" * 64}), encoding="utf-8")
    assert cache.get(key) is None
    identity = {**entry["identity"], "bracemj": "0.0.0"}
    checksum = _sha256_of_canonical({"identity": identity, "summary": SUMMARY})
    path.write_text(json.dumps({**entry, "identity": identity, "checksum": checksum}), encoding="utf-8")
    assert cache.get(key) is None
    assert cache.rejected == [key, key]
