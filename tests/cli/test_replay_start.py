"""What ``oitrack replay`` loads at its start: no module it does not need (OpenCV, scipy's optimize
and linalg, SQLAlchemy, the server), and only the kernel groups of its filter and rig
(:mod:`fusion._jit`). Each run is a fresh process, as a user runs it; its ``sys.modules`` and the
kernels it loaded are read at the end of the run."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: modules a replay must not import: the lazy imports of start time (issue #14). OpenCV is not among
#: them: a stereo start triangulates with cv2.triangulatePoints and undistorts with cv2.undistortPoints
#: (the library, not a copy; importing it costs ~20 ms with a warm page cache)
NOT_IMPORTED = ("scipy.optimize", "scipy.special", "sqlalchemy", "server", "fastapi", "uvicorn", "matplotlib")

_PROBE = """
import json, sys
sys.argv = ["oitrack", *sys.argv[1:]]
from cli.main import main
rc = main()
from fusion import _jit
nav = sys.modules.get("fusion._nav_kernels")
print(json.dumps({"rc": rc, "modules": sorted(m for m in sys.modules), "groups": sorted(_jit.loaded()),
                  "body_update_loaded": bool(nav and nav.body_update.overloads),
                  "frozen": __import__("gc").get_freeze_count() > 0}))
"""


def _simulate(path: Path, *extra: str) -> None:
    subprocess.run([sys.executable, "-c", "import sys; from cli.main import main; sys.exit(main())", "simulate",
                    "--duration", "1", "--seed", "3", "--out", str(path), *extra],
                   cwd=REPO, check=True, capture_output=True, timeout=300)


def _replay(rec: Path, out: Path, filter_name: str, *extra: str) -> dict:
    r = subprocess.run([sys.executable, "-c", _PROBE, "replay", str(rec), "--filter", filter_name, "--quiet",
                        "--out", str(out), *extra], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["rc"] == 0 and out.stat().st_size > 0
    return res


@pytest.fixture(scope="module")
def unit_recording(tmp_path_factory) -> Path:
    rec = tmp_path_factory.mktemp("start") / "freehand.bin"
    _simulate(rec, "--scenario", "freehand")
    return rec


def test_replay_imports_no_heavy_module_and_loads_only_its_kernels(unit_recording, tmp_path):
    res = _replay(unit_recording, tmp_path / "p.csv", "riekf")
    mods = set(res["modules"])
    assert not [m for m in NOT_IMPORTED if m in mods], "imported by oitrack replay"
    assert not any(m.startswith("server.") or m.startswith("storage.") for m in mods)
    assert "fusion._kernels" in mods  # the filter ran compiled
    # a Sensor Unit alone: the filter's, the camera's and the track's kernels, not the several bodies'
    assert res["groups"] == ["camera", "filter", "track"]
    assert not res["body_update_loaded"]
    assert res["frozen"]  # the start's objects were frozen (cli.main.started)


def test_indirect_and_optical_replays_load_their_groups(unit_recording, tmp_path):
    assert _replay(unit_recording, tmp_path / "i.csv", "riekf-indirect")["groups"] == \
        ["camera", "filter", "points", "track"]
    assert _replay(unit_recording, tmp_path / "o.csv", "optical")["groups"] == ["camera", "track"]


@pytest.mark.slow
def test_navigation_replay_loads_the_bodies_kernels(tmp_path):
    rec = tmp_path / "nav.bin"
    _simulate(rec, "--scenario", "navigation", "--rig", str(REPO / "rig" / "data" / "navigation-rig.json"))
    res = _replay(rec, tmp_path / "n.csv", "riekf")
    assert res["groups"] == ["bodies", "camera", "filter", "track"] and res["body_update_loaded"]
    assert not [m for m in NOT_IMPORTED if m in set(res["modules"])]


def test_help_imports_neither_numba_nor_numpy():
    code = ("import sys; sys.argv = ['oitrack', '--help']\nfrom cli.main import main\ntry:\n    main()\n"
            "except SystemExit:\n    pass\nimport json\nprint(json.dumps(sorted(sys.modules)), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    mods = set(json.loads(r.stderr.strip().splitlines()[-1]))
    assert "usage: oitrack" in r.stdout
    assert not [m for m in ("numba", "numpy", "cv2", "scipy", "sqlalchemy", "server", "fusion._kernels") if m in mods]
