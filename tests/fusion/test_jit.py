"""The kernel registry (:mod:`fusion._jit`): what a run loads, and that loading every group before
the device opens (the console) leaves nothing to load or compile once data flows.

The second is the console's guarantee that no kernel is compiled (or loaded) on the fusion thread
after the device opens: the console calls :func:`fusion.tracker.warm_up` (every group) before it
opens the device (``server.runtime``: status ``warming_up`` meanwhile); here every filter then
runs on a Sensor Unit recording and on a navigation rig's (several bodies, a tool tip), and no
compiled function of the project may gain a signature. A kernel added without a warm-up call of
its exact argument types fails this test. Fresh processes: what earlier tests compiled in this
one would hide a missing signature."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fusion import _jit

REPO = Path(__file__).resolve().parents[2]


def test_groups_for_a_run():
    assert _jit.groups_for("riekf") == ("camera", "track", "filter")
    assert _jit.groups_for("mekf", 3) == ("camera", "track", "filter", "bodies")
    assert "points" in _jit.groups_for("riekf-indirect") and "filter" not in _jit.groups_for("optical")
    # not a tracker's: the filters' spec entry points, the replay's decoder and CSV formatter (loaded by their callers)
    assert set(_jit.groups_for("riekf-indirect", 2)) | {"filter-spec", "decode", "csv"} == set(_jit.GROUPS)
    with pytest.raises(ValueError, match="unknown kernel group 'nope'"):
        _jit.load("nope")


def test_register_adds_a_warm_up_once():
    before = {g: list(v) for g, v in _jit.GROUPS.items()}
    try:
        _jit.register("test-group", "fusion._layout", "n_buf")
        _jit.register("test-group", "fusion._layout", "n_buf")
        assert _jit.GROUPS["test-group"] == [("fusion._layout", "n_buf")]
    finally:
        _jit.GROUPS.clear()
        _jit.GROUPS.update(before)


_PROBE = r"""
import json, sys
from numba.core.registry import CPUDispatcher
from fusion import _jit

def signatures():
    out = {}
    for name, mod in list(sys.modules.items()):
        if name.split(".")[0] not in ("fusion", "rig", "sim", "sensor", "pipeline", "calib_wizard"):
            continue
        for v in list(vars(mod).values()):
            if isinstance(v, CPUDispatcher):
                out[v.py_func.__module__ + "." + v.py_func.__name__] = sorted(map(str, v.overloads))
    return out

_jit.load_all()
import fusion.tracker  # every module with kernels, imported by the runs below
before = signatures()
from pipeline.jobs import ReplayOptions, replay_recording
from sensor.recording import read_recording
runs = {}
for rec in sys.argv[1:]:
    data, sidecar = read_recording(rec)
    for f in fusion.tracker.FILTERS:
        out = replay_recording(data, sidecar, f, options=ReplayOptions())
        runs[rec.rsplit("/", 1)[-1] + ":" + f] = len(out.result.estimates)
after = signatures()
new = {k: sorted(set(v) - set(before.get(k, []))) for k, v in after.items()}
print(json.dumps({"runs": runs, "kernels": len(before), "new": {k: v for k, v in new.items() if v}}))
"""


def _simulate(path: Path, *extra: str) -> None:
    subprocess.run([sys.executable, "-c", "import sys; from cli.main import main; sys.exit(main())", "simulate",
                    "--duration", "1.5", "--seed", "4", "--out", str(path), *extra],
                   cwd=REPO, check=True, capture_output=True, timeout=300)


@pytest.mark.slow
def test_loading_every_group_leaves_nothing_to_compile_while_tracking(tmp_path):
    unit, nav = tmp_path / "unit.bin", tmp_path / "nav.bin"
    _simulate(unit, "--scenario", "freehand")
    _simulate(nav, "--scenario", "navigation", "--rig", str(REPO / "rig" / "data" / "navigation-rig.json"))
    r = subprocess.run([sys.executable, "-c", _PROBE, str(unit), str(nav)], cwd=REPO, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["new"] == {}, "kernel signatures compiled or loaded after the warm-up"
    assert res["kernels"] >= 30
    # the runs did track: every filter on both rigs produced estimates
    assert len(res["runs"]) == 2 * 5 and min(res["runs"].values()) > 50, res["runs"]
