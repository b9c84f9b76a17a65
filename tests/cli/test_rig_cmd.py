"""``oitrack rig``: check/export without a store; import, export, list, history, activate, diff with one."""
from __future__ import annotations

import json

import numpy as np

from cli.main import main
from rig.io import load_rig


def _run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_check_and_export_without_a_store(tmp_path, capsys):
    out = tmp_path / "rig.json"
    rc, so, _ = _run(capsys, "rig", "export", "--out", out)
    assert rc == 0 and out.exists()
    rc, so, _ = _run(capsys, "rig", "check", out)
    assert rc == 0 and so.startswith("ok: 'thesis-reference-rig': 2 cameras")
    bad = json.loads(out.read_text())
    bad["cameras"][1]["K"] = [[1, 0], [0, 1]]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc, _, se = _run(capsys, "rig", "check", tmp_path / "bad.json")
    assert rc == 2 and "cameras[1].K" in se and len(se.strip().splitlines()) == 1


def test_import_export_round_trip_history_activate_diff(tmp_path, capsys):
    db = tmp_path / "cal.db"
    base = tmp_path / "base.json"
    _run(capsys, "rig", "export", "--out", base)
    rc, so, _ = _run(capsys, "rig", "import", base, "--db", db, "--name", "bench-1")
    assert rc == 0 and "created rig 'bench-1'" in so
    rc, so, _ = _run(capsys, "rig", "import", base, "--db", db, "--name", "bench-1")
    assert rc == 0 and "nothing changed" in so
    # a changed file: one new active version per changed calibration target
    doc = json.loads(base.read_text())
    doc["cameras"][1]["K"][0][0] += 2.5
    doc["imu"]["gyro_bias_rad_s"] = [1e-3, -2e-3, 5e-4]
    changed = tmp_path / "changed.json"
    changed.write_text(json.dumps(doc))
    rc, so, _ = _run(capsys, "rig", "import", changed, "--db", db, "--name", "bench-1", "--author", "bob")
    assert rc == 0 and "2 new active version(s)" in so and "camera[1] #1" in so and "gyro[0] #1" in so
    # export gives the imported document back
    out = tmp_path / "out.json"
    rc, so, _ = _run(capsys, "rig", "export", "--db", db, "--name", "bench-1", "--out", out)
    assert rc == 0 and "2 active calibration version(s)" in so
    a, b = load_rig(out), load_rig(changed)
    assert np.array_equal(a.cameras[1].K, b.cameras[1].K) and np.array_equal(a.imu.gyro_bias_rad_s, b.imu.gyro_bias_rad_s)
    assert json.loads(out.read_text()) == json.loads(changed.read_text())
    rc, so, _ = _run(capsys, "rig", "list", "--db", db)
    assert rc == 0 and "bench-1" in so and "2 active" in so
    rc, so, _ = _run(capsys, "rig", "history", "--db", db, "--name", "bench-1", "--kind", "camera")
    assert rc == 0 and len(so.strip().splitlines()) == 1 and "ACTIVE" in so and "camera[1] #1" in so and "by bob" in so
    # a second camera version, then roll back to the first with activate; diff between them
    doc["cameras"][1]["K"][0][0] += 1.0
    changed.write_text(json.dumps(doc))
    _run(capsys, "rig", "import", changed, "--db", db, "--name", "bench-1")
    from storage import open_store
    with open_store(db) as store:
        v1, v2 = store.history("bench-1", "camera")
    rc, so, _ = _run(capsys, "rig", "diff", "--db", db, v1.id, v2.id)
    assert rc == 0 and "* cameras[1].K  max |change| 1" in so and "  cameras[1].dist" in so
    rc, so, _ = _run(capsys, "rig", "activate", "--db", db, v1.id)
    assert rc == 0 and f"version {v1.id}" in so
    _run(capsys, "rig", "export", "--db", db, "--name", "bench-1", "--out", out)
    assert load_rig(out).cameras[1].K[0, 0] == v1.params["cameras[1].K"][0][0]


def test_clear_errors(tmp_path, capsys):
    db = tmp_path / "cal.db"
    base = tmp_path / "base.json"
    _run(capsys, "rig", "export", "--out", base)
    _run(capsys, "rig", "import", base, "--db", db)
    cases = [
        (("rig", "export", "--db", db, "--out", tmp_path / "x.json"), "needs --name"),
        (("rig", "export", "--db", db, "--name", "nope", "--out", tmp_path / "x.json"), "no rig 'nope'"),
        (("rig", "export", "--name", "x", "--out", tmp_path / "x.json"), "--name needs --db"),
        (("rig", "export", "--out", tmp_path / "no" / "x.json"), "does not exist"),
        (("rig", "activate", "--db", db, 999), "no calibration version 999"),
        (("rig", "history", "--db", db, "--name", "thesis-reference-rig", "--kind", "bogus"), "unknown calibration kind"),
        (("rig", "import", tmp_path / "missing.json", "--db", db), "no such rig file"),
        (("rig", "list", "--db", tmp_path / "nofolder" / "x.db"), "does not exist"),
    ]
    for argv, msg in cases:
        rc, _, se = _run(capsys, *argv)
        assert rc == 2 and msg in se and len(se.strip().splitlines()) == 1, (argv, se)
    # a file whose non-calibration fields differ cannot be versioned: refused, naming them
    doc = json.loads(base.read_text())
    doc["camera_rate_hz"] = 25
    (tmp_path / "other.json").write_text(json.dumps(doc))
    rc, _, se = _run(capsys, "rig", "import", tmp_path / "other.json", "--db", db)
    assert rc == 2 and "camera_rate_hz" in se


def test_check_lists_the_bodies_and_how_far_apart_they_are(tmp_path, capsys):
    from importlib import resources
    nav = json.loads(resources.files("rig").joinpath("data/navigation-rig.json").read_text())
    (tmp_path / "nav.json").write_text(json.dumps(nav))
    rc, so, _ = _run(capsys, "rig", "check", tmp_path / "nav.json")
    assert rc == 0 and "body 'Reference': tools[0], 4 markers, tip no (reference)" in so
    assert "'Reference' vs 'Stylus': whole body" in so and "alike below 4.2 mm" in so
    nav["tools"][1]["markers_T_m"] = nav["tools"][0]["markers_T_m"]  # a copy of the Reference
    (tmp_path / "twin.json").write_text(json.dumps(nav))
    rc, _, se = _run(capsys, "rig", "check", tmp_path / "twin.json")
    assert rc == 2 and "too alike" in se and "'Reference'" in se and "'Stylus'" in se
