"""The accelerometer wizard says "ready" only when the fit accepts the data (no ready-then-refused)."""
from calib_wizard.algorithms import CalibrationError
from calib_wizard.steps import make_wizard
from sensor.decoder import decode_bytes
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def test_ready_means_the_fit_accepts(thesis_rig):
    data, _ = SensorUnitSim(thesis_rig, "tumbling", 3, SimOptions()).generate(40.0)
    frames, _ = decode_bytes(data)
    w = make_wizard("accel", thesis_rig)
    t0 = frames[0].t_s
    k = 0
    states = []
    for T in (10, 16, 22, 28, 34, 40):
        chunk = []
        while k < len(frames) and frames[k].t_s - t0 < T:
            chunk.append(frames[k])
            k += 1
        w.feed(chunk)
        ok, reason = w.can_compute()
        try:
            w.compute()
            fit_ok = True
        except CalibrationError:
            fit_ok = False
        states.append((ok, fit_ok))
        if ok:
            assert fit_ok, f"ready at {T} s but the fit refuses"
        else:
            assert reason and w.progress()["fraction"] < 1.0
    assert states[0] == (False, False) and states[-1] == (True, True)
