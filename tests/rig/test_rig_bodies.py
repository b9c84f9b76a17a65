"""Several bodies in a rig (shared/rigs/README.md "Several bodies, tool tips, camera latency"):
parse, refusals naming the field, export round trip, look-alike marker models from first principles."""
import copy
import itertools
import json
from importlib import resources

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rig import separation as sep
from rig.io import RigError, load_rig, parse_rig, rig_to_dict, save_rig


@pytest.fixture()
def doc(shared_dir):
    return json.loads((shared_dir / "rigs" / "thesis-rig.json").read_text())


@pytest.fixture()
def nav_doc():
    return json.loads(resources.files("rig").joinpath("data/navigation-rig.json").read_text())


REF = [[0, 0, 0], [0.09, 0, 0], [0.025, 0.06, 0], [-0.04, 0.10, 0.0]]


def test_thesis_rig_has_one_body_and_defaults(doc):
    r = parse_rig(doc)
    assert r.tools == () and r.reference is None and r.body_names == ("tool",)
    assert all(c.max_blobs == 16 for c in r.cameras) and r.unit.tip_B_m is None
    assert rig_to_dict(r) == rig_to_dict(parse_rig(rig_to_dict(r)))
    out = rig_to_dict(r)  # nothing optional is invented on export
    assert "tools" not in out and "reference" not in out and "max_blobs" not in out["cameras"][0]
    assert "tip_B_m" not in out["sensor_units"][0]


def test_navigation_rig_bodies(nav_doc):
    r = parse_rig(nav_doc)
    assert r.body_names == ("tool", "Reference", "Stylus") and r.reference == "Reference"
    st = r.body("Stylus")
    assert st.kind == "tool" and st.index == 1 and st.frame == "T" and st.tip_field == "tools[1].tip_T_m"
    assert np.allclose(st.tip_X_m, nav_doc["tools"][1]["tip_T_m"])
    u = r.body("tool")
    assert u.inertial and u.tip_field == "sensor_units[0].tip_B_m"
    assert np.allclose(u.markers_X_m, r.unit.markers_B_m)  # a unit's body frame is B
    unit = st.as_unit()  # what the optical pose code takes: identity marker-body transform
    assert np.allclose(unit.markers_B_m, st.markers_X_m) and np.allclose(unit.tip_B_m, st.tip_X_m)
    assert r.reference_body.name == "Reference" and r.n_markers_total == 12
    with pytest.raises(KeyError, match="Stylus"):
        r.body("Pointer")


def test_navigation_rig_round_trip_keeps_unknown_fields(nav_doc, tmp_path):
    d = copy.deepcopy(nav_doc)
    d["tools"][0]["vendor"] = {"part": "RA-4"}
    d["cameras"][1]["max_blobs"] = 12
    r = parse_rig(d)
    assert r.cameras[1].max_blobs == 12
    save_rig(r, tmp_path / "nav.json")
    back = json.loads((tmp_path / "nav.json").read_text())
    assert back["tools"][0]["vendor"] == {"part": "RA-4"} and back["cameras"][1]["max_blobs"] == 12
    assert back["reference"] == "Reference" and back["tools"][1]["tip_T_m"] == d["tools"][1]["tip_T_m"]
    assert back["sensor_units"][0]["tip_B_m"] == d["sensor_units"][0]["tip_B_m"]
    assert rig_to_dict(load_rig(tmp_path / "nav.json")) == rig_to_dict(r)
    # a tip removed from the model is removed from the document (not kept from the raw source)
    from dataclasses import replace
    r2 = replace(r, tools=(r.tools[0], replace(r.tools[1], tip_T_m=None)))
    assert "tip_T_m" not in rig_to_dict(r2)["tools"][1]


def _with(doc, **changes):
    d = copy.deepcopy(doc)
    for k, v in changes.items():
        d[k] = v
    return d


@pytest.mark.parametrize("mutate, field, words", [
    (lambda d: d["tools"][1].__setitem__("name", "Reference"), "tools[1].name", "duplicate body name 'Reference'"),
    (lambda d: d["tools"][0].__setitem__("name", "tool"), "tools[0].name", "also sensor_units[0].name"),
    (lambda d: d.__setitem__("reference", "Patient"), "reference", "names no body: 'Patient'"),
    (lambda d: d.__setitem__("reference", 3), "reference", "must be a string"),
    (lambda d: d["tools"][0].pop("markers_T_m"), "tools[0].markers_T_m", "missing"),
    (lambda d: d["tools"][0].pop("name"), "tools[0].name", "missing"),
    (lambda d: d["tools"][0].__setitem__("name", " "), "tools[0].name", "empty"),
    (lambda d: d["tools"][0].__setitem__("markers_T_m", [[0, 0, 0], [0.1, 0, 0]]), "tools[0].markers_T_m", "at least 3"),
    (lambda d: d["tools"][1].__setitem__("tip_T_m", [0, 0]), "tools[1].tip_T_m", "shape"),
    (lambda d: d["sensor_units"][0].__setitem__("tip_B_m", [0, "x", 0]), "sensor_units[0].tip_B_m", "numeric"),
    (lambda d: d.__setitem__("tools", {"name": "x"}), "tools", "list"),
    (lambda d: d["tools"].__setitem__(0, "Reference"), "tools[0]", "object"),
    (lambda d: d["cameras"][0].__setitem__("max_blobs", 17), "cameras[0].max_blobs", "1..16"),
    (lambda d: d["cameras"][0].__setitem__("max_blobs", 2.5), "cameras[0].max_blobs", "whole number"),
    (lambda d: d["cameras"][1].__setitem__("max_blobs", 4), "cameras[1].max_blobs", "cannot serve"),
])
def test_bad_body_fields_name_the_field(nav_doc, mutate, field, words):
    bad = copy.deepcopy(nav_doc)
    mutate(bad)
    with pytest.raises(RigError) as ei:
        parse_rig(bad)
    assert ei.value.field == field, str(ei.value)
    assert words in str(ei.value)


def test_wiimote_cameras_serve_the_thesis_rig_but_refuse_the_navigation_rig(doc, nav_doc):
    for d in (doc, nav_doc):
        for c in d["cameras"]:
            c["max_blobs"] = 4
    assert parse_rig(doc).cameras[1].max_blobs == 4  # 4 markers: served
    with pytest.raises(RigError) as ei:
        parse_rig(nav_doc)
    msg = str(ei.value)
    assert ei.value.field == "cameras[0].max_blobs"
    assert "at most 4 blobs" in msg and "12 markers" in msg and "Reference 4" in msg


def _moved(markers, seed=0):
    R = Rotation.random(random_state=seed).as_matrix()
    return (np.asarray(markers) @ R.T + [0.3, -0.2, 0.1]).tolist()


@pytest.mark.parametrize("make, which", [
    (lambda d: d["tools"][1].__setitem__("markers_T_m", _moved(REF)), ("Reference", "Stylus")),
    # a copy of the Sensor Unit's markers on a tool (in another frame): alike
    (lambda d: d["tools"][1].__setitem__("markers_T_m", _moved(d["sensor_units"][0]["markers_M_m"], 3)),
     ("tool", "Stylus")),
    # a 3-marker tool that is a triangle of the 4-marker Reference: a frame of it is the Reference
    # with one marker hidden
    (lambda d: d["tools"][1].__setitem__("markers_T_m", _moved(REF[1:], 5)), ("Stylus", "Reference")),
])
def test_alike_marker_models_are_refused_naming_both(nav_doc, make, which):
    d = copy.deepcopy(nav_doc)
    make(d)
    with pytest.raises(RigError) as ei:
        parse_rig(d)
    msg = str(ei.value)
    assert "too alike" in msg and repr(which[0]) in msg and repr(which[1]) in msg
    assert ei.value.field.endswith("markers_T_m") or ei.value.field.endswith("markers_M_m")


def test_mirror_image_and_scaled_bodies_are_not_alike(nav_doc):
    # a mirror image cannot be rotated onto the original (the cameras see chirality) ...
    m = np.array(REF) + [0, 0, 0]
    m3 = np.c_[m[:, :2], [0.0, 0.01, 0.03, -0.02]]  # non-planar, so the mirror is a different body
    d = copy.deepcopy(nav_doc)
    d["tools"][0]["markers_T_m"] = m3.tolist()
    d["tools"][1]["markers_T_m"] = (m3 * [1, 1, -1]).tolist()
    s = sep.separation("a", m3, "b", m3 * [1, 1, -1], 1e-3)
    assert s.rms_m > 0.005  # 9 mm: far over the 4 mm threshold
    parse_rig(d)
    # ... and a body 10 % larger is 4+ mm away from the original: told apart
    d["tools"][1]["markers_T_m"] = (np.array(REF) * 1.1).tolist()
    d["tools"][0]["markers_T_m"] = REF
    parse_rig(d)


def test_threshold_is_five_sigma_of_triangulation_at_one_metre(nav_doc):
    r = parse_rig(nav_doc)
    sigma = sep.triangulation_sigma_m(r.cameras)
    # independent: the same from the pinhole model by finite differences of the rig's projection
    from fusion.camera import project
    X = np.array([0.0, 0.0, 1.0])
    J = []
    for cam in r.cameras:
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            J.append((project(cam, X + e) - project(cam, X - e))[0] / 2e-6)
    J = np.array(J).reshape(len(r.cameras), 3, 2).transpose(0, 2, 1).reshape(-1, 3)
    cov = 0.25 * np.linalg.inv(J.T @ J)
    assert sigma == pytest.approx(np.sqrt(np.trace(cov) / 3), rel=1e-5)
    assert 0.5e-3 < sigma < 1.2e-3  # about 0.37 / 0.26 mm laterally, 1.4 mm in depth
    assert sep.alike_threshold_m(r.cameras) == pytest.approx(5 * sigma)


def test_full_set_residual_against_brute_force():
    rng = np.random.default_rng(4)
    for _ in range(20):
        A = rng.uniform(-0.06, 0.06, (4, 3))
        B = np.vstack([A[[2, 0, 3]] @ Rotation.random(random_state=rng).as_matrix().T, rng.uniform(-0.06, 0.06, (2, 3))])
        B = B + rng.normal(0, 0.0005, B.shape)
        a = A[[0, 2, 3]]
        want = min(sep.kabsch_rms(a, B[list(p)]) for p in itertools.permutations(range(5), 3))
        got, idx = sep.full_set_residual(a, B, np.inf)
        assert got == pytest.approx(want, rel=1e-9)
        assert got < 0.001 and idx[:3] == (1, 0, 2)
        # the distance prune never removes the best one when its RMS is under the threshold
        got2, _ = sep.full_set_residual(a, B, 2 * np.sqrt(3) * 0.002)
        assert got2 == pytest.approx(got)


def test_kabsch_rms_matches_scipy():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 3))
    B = A @ Rotation.random(random_state=1).as_matrix().T + rng.normal(0, 0.01, (6, 3)) + 5.0
    a, b = A - A.mean(0), B - B.mean(0)
    rot, rssd = Rotation.align_vectors(b, a)
    assert sep.kabsch_rms(A, B) == pytest.approx(rssd / np.sqrt(6), rel=1e-9)


def test_example_rig_triangles_are_apart(nav_doc):
    """Also the partial coincidences (not refused, see rig.separation) are avoided by the example rig."""
    r = parse_rig(nav_doc)
    thr = sep.alike_threshold_m(r.cameras)
    for a, b in itertools.combinations(r.bodies, 2):
        assert sep.subset_separation(a.markers_X_m, b.markers_X_m) > 2 * thr, (a.name, b.name)
