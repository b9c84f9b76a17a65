"""Recordings index: add, update by path, list, get, bad sidecars refused."""
import copy
import hashlib
import json

import pytest

from storage import NotFoundError, StoreError


@pytest.fixture()
def sidecar(rig_doc):
    data = b"\x00\x01\x02" * 100
    return {"schema": "oitrack.recording/1", "source": "serial:/dev/ttyACM0", "rig": rig_doc,
            "start_time_utc": "2026-03-01T10:00:00.250+00:00", "byte_count": len(data),
            "sha256": hashlib.sha256(data).hexdigest(), "complete": False, "lost_bytes": 0}


def test_add_update_list_get(store, sidecar, tmp_path):
    p = tmp_path / "rec-a.bin"
    r = store.add_recording(p, sidecar, author="rec")
    assert r.path == str(p.resolve()) and r.rig_name == "thesis-reference-rig" and not r.complete
    assert r.start_time_utc.isoformat() == "2026-03-01T10:00:00.250000+00:00" and r.byte_count == 300
    done = dict(sidecar, complete=True, byte_count=600)
    r2 = store.add_recording(str(p), done)  # same path: updated, same id
    assert r2.id == r.id and r2.complete and r2.byte_count == 600 and r2.sidecar["lost_bytes"] == 0
    early = dict(sidecar, start_time_utc="2026-02-01T09:00:00Z", rig=None)
    r3 = store.add_recording(tmp_path / "rec-b.bin", early)
    assert r3.rig_name is None
    assert [x.id for x in store.list_recordings()] == [r3.id, r.id]  # by start time
    assert [x.id for x in store.list_recordings(rig_name="thesis-reference-rig")] == [r.id]
    assert store.get_recording(r.id) == r2 and store.get_recording(p).id == r.id
    d = json.loads(json.dumps(r2.to_dict()))
    assert d["start_time_utc"].endswith("+00:00") and d["sidecar"]["schema"] == "oitrack.recording/1"
    assert [a.action for a in store.audit()][-3:] == ["add_recording", "update_recording", "add_recording"]
    with pytest.raises(NotFoundError):
        store.get_recording(999)


@pytest.mark.parametrize("mutate, words", [
    (lambda s: s.__setitem__("schema", "oitrack.recording/0"), "schema"),
    (lambda s: s.pop("sha256"), "sha256: missing"),
    (lambda s: s.__setitem__("sha256", "abc"), "64 hex"),
    (lambda s: s.__setitem__("byte_count", -1), "byte_count"),
    (lambda s: s.__setitem__("complete", "yes"), "complete"),
    (lambda s: s.__setitem__("start_time_utc", "yesterday"), "ISO 8601"),
    (lambda s: s.__setitem__("start_time_utc", "2026-03-01T10:00:00"), "UTC offset"),
    (lambda s: s.__setitem__("rig", "thesis"), "rig"),
])
def test_bad_sidecar_refused(store, sidecar, tmp_path, db_dump, mutate, words):
    bad = copy.deepcopy(sidecar)
    mutate(bad)
    before = db_dump()
    with pytest.raises(StoreError, match=words):
        store.add_recording(tmp_path / "x.bin", bad)
    assert db_dump() == before
