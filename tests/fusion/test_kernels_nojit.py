"""The compiled kernels against themselves run as plain Python (``NUMBA_DISABLE_JIT=1``).

There is one implementation of every hot operation (:mod:`fusion._kernels`); its readable
reference is the same source interpreted. A subprocess without JIT replays the same recorded
inputs through every path (``_kernel_runs.py``) and every number must agree with the compiled run
to rounding: numba compiles without fastmath (no reassociation, no contraction), so the two are
expected to agree to the last bit; the tolerance only allows for a libm that differs in the last
place. The first-principles checks (finite differences, Van Loan, invariance, NEES) run on the
compiled kernels in the other filter tests.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from _kernel_runs import inputs, run_all

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def test_compiled_kernels_equal_the_interpreted_reference(thesis_rig, tmp_path):
    d = inputs(thesis_rig)
    np.savez(tmp_path / "in.npz", **d)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=os.pathsep.join([str(REPO), str(HERE)]))
    subprocess.run([sys.executable, str(HERE / "_kernel_runs.py"), str(tmp_path / "in.npz"), str(tmp_path / "out.npz")],
                   check=True, cwd=str(REPO), env=env, timeout=600)
    ref = dict(np.load(tmp_path / "out.npz"))
    got = run_all(thesis_rig, d)
    assert set(got) == set(ref)
    assert len(got) > 100
    for key in sorted(got):
        a, b = got[key], ref[key]
        assert a.shape == b.shape, key
        scale = max(float(np.nanmax(np.abs(b))) if b.size and np.isfinite(b).any() else 0.0, 1e-300)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * scale, equal_nan=True, err_msg=key)
    # the runs did what they are meant to exercise
    assert got["riekf.linear.n"][1] > 40 and got["points.n"][1] > 10
    assert np.isnan(got["riekf.time.refused"]).sum() == 0 and got["riekf.time.refused"][0] == 1
    assert got["riekf.time.n"][4] == 2 and got["riekf.time.n"][2] == 2  # gaps, out of order
    # the time-offset states moved (one shared; one per camera)
    assert got["riekf.linear.td1.td"][0] != 0.0 and np.all(got["riekf.zoh.td2.td"][:2] != 0.0)


def test_importing_the_filters_loads_no_kernels():
    """Importing the filters (or the camera model) neither imports numba nor compiles anything."""
    code = ("import sys; import fusion.riekf, fusion.liekf, fusion.mekf, fusion.indirect, fusion.camera; "
            "assert 'numba' not in sys.modules, 'numba imported at import time'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(REPO))
