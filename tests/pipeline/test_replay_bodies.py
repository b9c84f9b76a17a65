"""``oitrack replay --body NAME [--relative-to NAME]`` on a navigation recording: the same leading
columns, against the simulator's per-tool truth; clear errors for bad names; the default output of
a one-body recording unchanged by the options' existence (its columns)."""
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest

from bench.metrics import attitude_errors_C, rmse
from fusion import so3
from pipeline.replay import BODY_CSV_COLUMNS
from sim.truth import body_csv_path

OITRACK = [sys.executable, "-m", "cli.main"]
NAV_RIG = str(resources.files("rig").joinpath("data/navigation-rig.json"))


@pytest.fixture(scope="module")
def nav_rec(tmp_path_factory):
    d = tmp_path_factory.mktemp("navrec")
    rec, truth = d / "nav.bin", d / "truth.csv"
    r = subprocess.run([*OITRACK, "simulate", "--scenario", "navigation", "--rig", NAV_RIG, "--duration", "5",
                        "--seed", "2", "--out", str(rec), "--truth", str(truth)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return rec, truth


def _replay(rec, out, *args):
    return subprocess.run([*OITRACK, "replay", str(rec), "--out", str(out), "--quiet", *args], capture_output=True,
                          text=True, timeout=300)


def _truth(truth_csv, name):
    d = np.genfromtxt(body_csv_path(truth_csv, name), delimiter=",", names=True)
    return d


def _interp(t, d, cols):
    return np.column_stack([np.interp(t, d["t_s"], d[c]) for c in cols])


@pytest.mark.slow
def test_body_and_relative_poses_against_truth(nav_rec, tmp_path):
    rec, truth = nav_rec
    out = tmp_path / "rel.csv"
    r = _replay(rec, out, "--body", "Stylus", "--relative-to", "Reference")
    assert r.returncode == 0, r.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header[:8] == ["t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz"] and tuple(header) == BODY_CSV_COLUMNS
    d = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    t = d["t_s"]
    assert abs(np.median(np.diff(t)) - 0.004) < 1e-9  # the IMU rate
    m = t > t[0] + 1.0
    S, R = _truth(truth, "Stylus"), _truth(truth, "Reference")
    pc, qc = ("px_m", "py_m", "pz_m"), ("qw", "qx", "qy", "qz")
    pS, pR = _interp(t, S, pc), _interp(t, R, pc)
    qS, qR = _interp(t, S, qc), _interp(t, R, qc)  # (rows 4 ms apart, exposures on IMU instants)
    qS /= np.linalg.norm(qS, axis=1, keepdims=True)
    qR /= np.linalg.norm(qR, axis=1, keepdims=True)
    RR = so3.quat_to_rot_batch(qR)
    p_true = np.einsum("nji,nj->ni", RR, pS - pR)
    q_true = np.array([so3.quat_mul(so3.quat_conj(a), b) for a, b in zip(qR, qS)])  # q_XR = q_RC^-1 q_XC
    p = np.c_[d["px_m"], d["py_m"], d["pz_m"]]
    q = np.c_[d["qw"], d["qx"], d["qy"], d["qz"]]
    assert 1e3 * rmse((p - p_true)[m]) < 2.0
    assert np.degrees(rmse(attitude_errors_C(q_true[m], q[m]))) < 1.0
    tip_true = np.einsum("nji,nj->ni", RR, _interp(t, S, ("tipx_m", "tipy_m", "tipz_m")) - pR)
    tip = np.c_[d["tipx_m"], d["tipy_m"], d["tipz_m"]]
    assert 1e3 * rmse((tip - tip_true)[m]) < 3.0 and np.all(d["tip_r95_mm"][m] > 0)
    assert set(d["status"][m]) == {"tracking"}
    # in C alone
    out2 = tmp_path / "c.csv"
    from cli.main import main

    assert main(["replay", str(rec), "--out", str(out2), "--quiet", "--body", "Stylus"]) == 0
    c = np.genfromtxt(out2, delimiter=",", names=True, dtype=None, encoding="utf-8")
    mc = c["t_s"] > c["t_s"][0] + 1.0
    assert 1e3 * rmse((np.c_[c["px_m"], c["py_m"], c["pz_m"]] - _interp(c["t_s"], S, pc))[mc]) < 1.5


@pytest.mark.parametrize("args, text", [
    (("--body", "Nope"), "--body: no body 'Nope'"),
    (("--relative-to", "Nope"), "--relative-to: no body 'Nope'"),
    (("--body", "Stylus", "--relative-to", "Stylus"), "the same body 'Stylus'"),
])
def test_bad_names_are_one_line_errors(nav_rec, tmp_path, capsys, args, text):
    from cli.main import main  # in-process: the names are checked before any replay

    code = main(["replay", str(nav_rec[0]), "--out", str(tmp_path / "x.csv"), "--quiet", *args])
    err = capsys.readouterr().err
    assert code != 0 and text in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    if "no body" in text:
        assert "(bodies: tool, Reference, Stylus)" in err
    assert not (tmp_path / "x.csv").exists()


def _spec_body_csv(estimates, body, relative_to, tip_X_m) -> str:
    """One row at a time, each value formatted by Python's ``%`` (the specification of the format)."""
    import math

    from pipeline.replay import body_rows

    lines = [",".join(BODY_CSV_COLUMNS)]
    for t, p, q, P, status, b, tip in body_rows(estimates, body, relative_to, tip_X_m):
        sd = np.sqrt(np.clip(np.diag(P), 0.0, None))
        tail = [b.rms_px, b.rms_mm, b.nis, *(tip.p_F if tip is not None else (math.nan,) * 3),
                tip.r95_mm if tip is not None else math.nan]
        lines.append(",".join("%.10g" % v for v in [t, *p, *q, *sd]) + f",{status.value},"
                     + ",".join("%.6g" % v for v in tail))
    return "\n".join(lines) + "\n"


def test_body_csv_is_the_row_at_a_time_format(nav_rec, monkeypatch):
    """The compiled formatter's body rows: the bytes of Python's ``%`` row by row, over chunks."""
    import io

    from pipeline import replay as rp
    from pipeline.jobs import ReplayOptions, replay_recording
    from sensor.recording import read_recording

    data, sidecar = read_recording(str(nav_rec[0]))
    out = replay_recording(data, sidecar, "riekf", options=ReplayOptions())
    ests = out.result.estimates[:600]
    monkeypatch.setattr(rp, "_CSV_CHUNK", 97)  # several chunks and a partial one
    for body, rel in (("Stylus", "Reference"), ("Stylus", None), ("Reference", None), ("tool", None)):
        buf = io.StringIO()
        n = rp.body_rows_to_csv(ests, buf, body, rel, None)
        assert buf.getvalue() == _spec_body_csv(ests, body, rel, None), (body, rel)
        assert n == buf.getvalue().count("\n") - 1 and n > 300
