"""Import / export: round trips, versions only for changed kinds, refusal of unversioned changes."""
import copy
import json

import numpy as np
import pytest

from fusion import so3
from storage import StoreError


def test_export_import_round_trip(store, rig_id, tmp_path):
    store.add_version(rig_id, "stereo", 1, {"cameras[1].R_Ci_C": so3.exp(np.radians([0.2, 13.9, 1.7]))}, {}, None,
                      "a", "", activate=True)
    out = tmp_path / "exported.json"
    assert store.export_rig(rig_id, out, author="exp") == out
    assert json.loads(out.read_text()) == store.active_rig_doc(rig_id)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []  # atomic: no temporary left
    # importing the export into the same rig changes nothing
    gen = store.generation(rig_id)
    res = store.import_rig(out, "bench", author="imp")
    assert not res.created_rig and res.versions == () and store.generation(rig_id) == gen
    # importing it as a new rig, then exporting that, gives the same document
    res2 = store.import_rig(out, "bench-copy", author="imp")
    assert res2.created_rig and res2.rig.name == "bench-copy"
    out2 = tmp_path / "copy.json"
    store.export_rig("bench-copy", out2)
    assert json.loads(out2.read_text()) == json.loads(out.read_text())
    assert [a.action for a in store.audit("bench")][-2:] == ["export", "import"]
    assert store.audit("bench")[-2].detail["path"] == str(out.resolve())


def test_import_creates_activated_versions_only_for_changed_kinds(store, rig_id, rig_doc, tmp_path):
    new = copy.deepcopy(rig_doc)
    new["cameras"][1]["K"][0][0] += 4.0
    new["gravity_C_m_s2"] = [0.0, 9.806, 0.05]
    new["imu"]["noise"]["gyro_white_rad_s_rtHz"] = 0.0015
    src = tmp_path / "edited.json"
    src.write_text(json.dumps(new))
    seen = []
    store.subscribe(lambda *ev: seen.append(ev))
    res = store.import_rig(src, "bench", author="carol", note="site visit")
    got = sorted((v.kind, v.index, v.number, v.active) for v in res.versions)
    assert got == [("camera", 1, 1, True), ("gravity", 0, 1, True), ("noise", 0, 1, True)]
    noise = next(v for v in res.versions if v.kind == "noise")
    assert set(noise.params) == {f"imu.noise.{k}" for k in rig_doc["imu"]["noise"]}  # the whole kind
    assert noise.author == "carol" and noise.note == "site visit"
    assert store.generation(rig_id) == 3 and len(seen) == 3
    out = tmp_path / "back.json"
    store.export_rig(rig_id, out)
    assert json.loads(out.read_text()) == new
    # import again: nothing differs any more
    assert store.import_rig(src, "bench").versions == ()
    # import the original: a roll-forward to the old values as new versions (history is kept)
    res = store.import_rig(copy.deepcopy(rig_doc), "bench")
    assert sorted(v.number for v in res.versions) == [2, 2, 2]
    assert store.active_rig_doc(rig_id) == rig_doc


@pytest.mark.parametrize("mutate, named", [
    (lambda d: d["filter"].__setitem__("pixel_noise_px_rtHz", 2.0), "filter.pixel_noise_px_rtHz"),
    (lambda d: d["sensor_units"][0]["markers_M_m"][0].__setitem__(0, -0.031), "sensor_units[0].markers_M_m"),
    (lambda d: d.__setitem__("vendor", {"serial": 7}), "vendor"),
    (lambda d: d["cameras"].append(copy.deepcopy(d["cameras"][1])), "cameras"),
])
def test_import_refuses_unversioned_changes(store, rig_id, rig_doc, db_dump, mutate, named):
    new = copy.deepcopy(rig_doc)
    new["cameras"][1]["K"][0][0] += 4.0  # a versionable change that must not be written either
    mutate(new)
    before = db_dump()
    with pytest.raises(StoreError, match="not versioned") as ei:
        store.import_rig(new, "bench")
    assert named in str(ei.value)
    assert db_dump() == before


def test_import_refuses_invalid_document(store, rig_id, rig_doc, db_dump, tmp_path):
    bad = copy.deepcopy(rig_doc)
    bad["cameras"][1]["R_Ci_C"][0][1] = 0.3
    before = db_dump()
    with pytest.raises(ValueError, match=r"cameras\[1\]\.R_Ci_C"):
        store.import_rig(bad, "bench")
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        store.import_rig(p, "x")
    assert db_dump() == before


def test_export_refuses_missing_folder(store, rig_id, tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        store.export_rig(rig_id, tmp_path / "nope" / "rig.json")
