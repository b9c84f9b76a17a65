"""One body's track: the loss reason decides what survives a loss; estimates carry what is published."""
import numpy as np
import pytest

from fusion.tracker import Tracker
from fusion.types import CameraObservation, ImuSample, LossReason, TrackStatus
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def inputs(thesis_rig):
    data, _ = SensorUnitSim(thesis_rig, "freehand", 4, SimOptions()).generate(4.0)
    return to_inputs(decode_bytes(data)[0], thesis_rig)


def _run_until(tr, inputs, t_s):
    k = 0
    for k, inp in enumerate(inputs):
        if inp.t_s > t_s:
            break
        tr.step(inp)
    return k


@pytest.mark.parametrize("reason, kept", [(LossReason.NO_MARKERS, True), (LossReason.UNCERTAINTY, True),
                                          (LossReason.UNASSOCIATED, True), (LossReason.DIVERGENCE, False)])
def test_biases_survive_a_loss_unless_the_filter_diverged(thesis_rig, inputs, reason, kept):
    tr = Tracker(thesis_rig, "riekf")
    k = _run_until(tr, inputs, 3.0)
    track = tr.tracks[thesis_rig.unit.name]
    ba = tr.filter.state.a_b_B_m_s2
    assert np.linalg.norm(ba) > 0.0
    track.lose(reason, "test")
    assert tr.status == TrackStatus.LOST and tr.health()["loss_reason"] == reason.name.lower()
    ests = [tr.step(i) for i in inputs[k:]]
    assert tr.health()["initialisations"] == 2 and tr.status == TrackStatus.TRACKING
    lost = [e for e in ests if e is not None and e.status == TrackStatus.LOST]
    assert lost and lost[0].loss_reason is reason  # until it re-initialises, a lost estimate says why
    first = next(e for e in ests if e is not None and e.status == TrackStatus.TRACKING)
    assert first.loss_reason is reason  # the estimate says why the track was last lost
    after = first.a_b_B_m_s2
    if kept:
        assert np.linalg.norm(after - ba) < 0.2 * np.linalg.norm(ba) + 1e-3
    else:
        assert np.linalg.norm(after) < 0.5 * np.linalg.norm(ba)  # started again from zero


def test_estimates_carry_everything_the_runtime_publishes(thesis_rig, inputs):
    tr = Tracker(thesis_rig, "riekf")
    ests = [e for e in (tr.step(i) for i in inputs) if e is not None]
    e = ests[-1]
    assert e.filter == "riekf" and e.body == thesis_rig.unit.name and e.status == TrackStatus.TRACKING
    assert e.loss_reason is LossReason.NONE
    # the NIS of the last correction (one camera, 4 markers): 2 dof per marker used
    assert e.nis_dof == 2 * e.markers_used[1] == 8 and np.isfinite(e.nis)
    assert len(e.markers_used) == len(thesis_rig.cameras)
    # only step() drives it, and health() is plain numbers and strings
    h = tr.health()
    assert h["status"] == "tracking" and h["loss_reason"] == "" and h["nis_dof"] == e.nis_dof


def test_optical_estimates_are_one_per_exposure(thesis_rig, inputs):
    tr = Tracker(thesis_rig, "optical")
    out = [tr.step(i) for i in inputs]
    n_exp = sum(isinstance(i, CameraObservation) for i in inputs) // 2
    ests = [e for e in out if e is not None]
    assert abs(len(ests) - n_exp) <= 1
    assert all(e is None for e, i in zip(out, inputs) if isinstance(i, ImuSample))
    assert ests[-1].filter == "optical" and ests[-1].status == TrackStatus.TRACKING
