"""``oitrack batch replay`` on real Dask clusters: a LocalCluster it starts, and an existing scheduler.

Each pair's CSV must be byte for byte the CSV of ``oitrack replay``; failed pairs (corrupt bytes, an
unreadable sidecar) are reported and the others complete; the summary scores against the truth CSV
beside a recording; plots are PNGs."""
from __future__ import annotations

import csv
import json
import os

import pytest

from cli.main import main

pytest.importorskip("distributed", reason="the [fleet] extra (dask[distributed]) is not installed")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    assert main(["simulate", "--scenario", "freehand", "--duration", "6", "--seed", "7",
                 "--out", str(d / "fh.bin"), "--truth", str(d / "fh.truth.csv")]) == 0
    assert main(["simulate", "--scenario", "static", "--duration", "3", "--seed", "8", "--out", str(d / "st.bin")]) == 0
    assert main(["simulate", "--scenario", "static", "--duration", "1.5", "--seed", "9",
                 "--out", str(d / "short.bin")]) == 0
    (d / "junk.bin").write_bytes(os.urandom(3000))  # no frame decodes: the tracker never starts
    (d / "badside.bin").write_bytes((d / "st.bin").read_bytes())
    (d / "badside.json").write_text("{not json")  # the sidecar cannot be read
    return d


def _rows(out):
    with open(out / "summary.csv", newline="") as fh:
        return {(r["recording"].rsplit("/", 1)[-1], r["filter"]): r for r in csv.DictReader(fh)}


def test_local_cluster_batch(recordings, tmp_path, capsys):
    d = recordings
    out = tmp_path / "out"
    recs = [str(d / n) for n in ("fh.bin", "junk.bin", "st.bin", "badside.bin")]
    rc = main(["batch", "replay", *recs, "--filters", "riekf,mekf", "--out", str(out), "--workers", "2"])
    captured = capsys.readouterr()
    assert rc == 1  # some pairs failed ...
    assert "4 of 8 pairs failed" in captured.err
    rows = _rows(out)
    assert len(rows) == 8
    for f in ("riekf", "mekf"):  # ... and the others completed
        assert rows[("fh.bin", f)]["ok"] == "True" and rows[("st.bin", f)]["ok"] == "True"
        assert "no estimate" in rows[("junk.bin", f)]["error"]
        assert "sidecar is not valid JSON" in rows[("badside.bin", f)]["error"]
        # the CSV is the one `oitrack replay` writes for the same recording and filter
        for name in ("fh", "st"):
            ref = tmp_path / f"ref-{name}-{f}.csv"
            assert main(["replay", str(d / f"{name}.bin"), "--filter", f, "--out", str(ref), "--quiet"]) == 0
            assert (out / f"{name}.{f}.csv").read_bytes() == ref.read_bytes()
        fh = rows[("fh.bin", f)]
        assert 0.05 < float(fh["pos_rmse_mm"]) < 3.0 and 0.0 < float(fh["att_rmse_deg"]) < 1.0
        assert 0.5 < float(fh["nis_per_dof"]) < 2.0 and int(fh["losses"]) == 0
        assert rows[("st.bin", f)]["pos_rmse_mm"] == ""  # no truth beside it
    assert not (out / "junk.riekf.csv").exists()
    workers = {rows[k]["worker"] for k in rows if rows[k]["ok"] == "True"}
    assert 1 <= len(workers) <= 2  # ran in the cluster's worker processes, not here
    assert str(os.getpid()) not in {w.rsplit(":", 1)[-1] for w in workers}
    for png in ("rmse.png", "nis.png", "errors-001-fh.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "4 of 8 pairs done" in captured.out and "fh.bin | riekf | yes |" in captured.out
    assert (out / "summary.md").read_text().count("FAILED") == 4
    assert [p.name for p in out.iterdir() if p.name.endswith(".tmp")] == []


def test_existing_scheduler(recordings, tmp_path, capsys):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        worker_pids = set(client.run(os.getpid).values())
        out = tmp_path / "sched"
        rc = main(["batch", "replay", str(recordings / "short.bin"), "--filters", "optical", "--out", str(out),
                   "--scheduler", cluster.scheduler_address, "--no-plots", "--quiet"])
        assert rc == 0, capsys.readouterr().err
        row = _rows(out)[("short.bin", "optical")]
        assert int(row["worker"].rsplit(":", 1)[-1]) in worker_pids  # it ran on that cluster's worker
        assert int(row["estimates"]) > 50 and row["nis_per_dof"] == ""  # one pose per exposure, no NIS
        ref = tmp_path / "ref.csv"
        assert main(["replay", str(recordings / "short.bin"), "--filter", "optical", "--out", str(ref), "--quiet"]) == 0
        assert (out / "short.optical.csv").read_bytes() == ref.read_bytes()
        assert not (out / "rmse.png").exists()


@pytest.mark.parametrize("argv, words", [
    (["batch", "replay", "nope.bin", "--out", "X"], "no such recording"),
    (["batch", "replay", "REC", "--filters", "riekf,kalman", "--out", "X"], "unknown filter"),
    (["batch", "replay", "REC", "--out", "/nonexistent/dir/out"], "does not exist"),
    (["batch", "replay", "REC", "--out", "X", "--workers", "0"], "at least 1"),
    (["batch", "replay", "REC", "--out", "X", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "--workers"),
])
def test_bad_arguments_are_one_line(recordings, tmp_path, capsys, argv, words):
    argv = [a.replace("REC", str(recordings / "st.bin")).replace("X", str(tmp_path / "o")) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and words in err and len(err.splitlines()) == 1


def test_unreachable_scheduler_is_one_line(recordings, tmp_path, capsys):
    from storage.pgcluster import free_port

    rc = main(["batch", "replay", str(recordings / "st.bin"), "--out", str(tmp_path / "o"),
               "--scheduler", f"tcp://127.0.0.1:{free_port()}", "--scheduler-timeout", "1", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "cannot reach the Dask scheduler" in err and len(err.splitlines()) == 1
    json.dumps(err)
