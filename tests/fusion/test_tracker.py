"""Tracker: initialisation from nothing, association under bad blobs, occlusion, recovery, late frames."""
from dataclasses import replace

import numpy as np
import pytest

from bench.metrics import TruthSeries, attitude_errors_C, rmse
from fusion.params import FilterParams
from fusion.tracker import Tracker, TrackerConfig
from fusion.types import CameraObservation, ImuSample, TrackStatus
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes
from sim.options import Occlusion, SimOptions
from sim.sensor_unit import SensorUnitSim


def _run(rig, scenario="freehand", duration=6.0, seed=3, options=None, filter_name="riekf", inputs=None, **tk):
    if inputs is None:
        data, truth = SensorUnitSim(rig, scenario, seed, options or SimOptions()).generate(duration)
        frames, _ = decode_bytes(data)
        inputs = to_inputs(frames, rig)
    else:
        truth = None
    tr = Tracker(rig, filter_name, **tk)
    ests = [tr.step(i) for i in inputs]
    return tr, [e for e in ests if e is not None], truth, inputs


def _errors(ests, truth):
    T = TruthSeries(truth.t_s, truth.p_C, truth.q_BC).at(np.array([e.t_s for e in ests]))
    ep = T.p_C - np.array([e.p_C for e in ests])
    eth = attitude_errors_C(T.q_BC, np.array([e.q_BC for e in ests]))
    return np.array([e.t_s for e in ests]), ep, eth


def test_initialises_from_nothing_and_tracks(thesis_rig):
    tr, ests, truth, _ = _run(thesis_rig)
    assert tr.health()["initialisations"] == 1 and tr.status == TrackStatus.TRACKING
    t, ep, eth = _errors(ests, truth)
    first = t[0] - truth.t_s[0]
    assert first < 0.1, f"first estimate only after {first:.3f} s"
    m = t > t[0] + 2.0
    assert rmse(ep[m]) < 1.0e-3
    assert np.degrees(rmse(eth[m])) < 0.2
    # pixel noise estimated from the data: 0.3 px + rounding -> 0.42 px, not the rig's 10.6 px
    assert 0.33 < tr.health()["sigma_px"] < 0.52


def test_spurious_blobs_and_missing_markers(thesis_rig):
    opts = SimOptions(spurious_prob=0.5, occlusions=(Occlusion(2.0, 3.5, markers=(1,), cameras=(0,)),
                                                    Occlusion(3.0, 4.0, markers=(2, 3), cameras=(1,))))
    tr, ests, truth, _ = _run(thesis_rig, options=opts)
    h = tr.health()
    assert h["losses"] == 0 and h["rejected_blobs_total"] > 50  # spurious blobs were refused
    t, ep, _ = _errors(ests, truth)
    m = t > t[0] + 1.5
    assert np.linalg.norm(ep[m], axis=1).max() < 2.5e-3
    assert rmse(ep[m]) < 0.8e-3


def test_full_occlusion_coasts_and_grows_uncertainty(thesis_rig):
    t0 = 1.0  # device time of the first sample (sim default start)
    opts = SimOptions(occlusions=(Occlusion(8.0, 8.3),))  # after the biases have converged
    tr, ests, truth, _ = _run(thesis_rig, options=opts, duration=9.0)
    t = np.array([e.t_s for e in ests])
    status = np.array([e.status for e in ests], dtype=object)
    sig = np.array([np.sqrt(np.trace(e.P_pose[:3, :3])) for e in ests])
    during = (t > t0 + 8.15) & (t < t0 + 8.3)
    before = (t > t0 + 7.5) & (t < t0 + 7.99)
    assert during.sum() > 20 and before.sum() > 50
    assert all(s is TrackStatus.COASTING for s in status[during])
    assert sig[during].max() > 3 * sig[before].mean()
    after = t > t0 + 8.5
    assert status[after][-1] == TrackStatus.TRACKING and tr.health()["losses"] == 0
    _, ep, _ = _errors(ests, truth)
    hidden = (t > t0 + 8.0) & (t < t0 + 8.3)
    # IMU white noise alone gives sigma_p = xi_a sqrt(t^3/3) = 2.6 mm per axis after 0.3 s, so a bound
    # on the maximum would be luck; the RMS over the window is 1.3 mm per axis by the same physics
    assert rmse(ep[hidden]) < 4e-3
    # and the reported covariance covers the error (3 sigma on the pose NEES of each sample)
    P = np.array([e.P_pose[:3, :3] for e in ests])[hidden]
    d2 = np.einsum("ni,ni->n", ep[hidden], np.linalg.solve(P, ep[hidden][:, :, None])[:, :, 0])
    assert np.mean(d2) < 3 * 3 and np.max(d2) < 25


def test_recovers_from_forced_divergence(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 5, SimOptions()).generate(6.0)
    inputs = to_inputs(decode_bytes(data)[0], thesis_rig)
    tr = Tracker(thesis_rig, "riekf")
    ests = []
    kicked = False
    for inp in inputs:
        if not kicked and isinstance(inp, ImuSample) and inp.t_s > 3.0:
            f = tr.filter
            x = f.state
            x.p_C = x.p_C + np.array([0.08, -0.05, 0.0])  # a 9 cm jump the filter does not know of
            f.initialize(f.t_s, x, f.covariance_common())
            kicked = True
        e = tr.step(inp)
        if e is not None:
            ests.append(e)
    h = tr.health()
    assert h["losses"] >= 1 and h["initialisations"] >= 2
    t, ep, _ = _errors(ests, truth)
    assert tr.status == TrackStatus.TRACKING
    assert rmse(ep[t > t[-1] - 1.0]) < 1.5e-3


def test_late_camera_frames_are_applied_by_rollback(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 7, SimOptions()).generate(4.0)
    inputs = to_inputs(decode_bytes(data)[0], thesis_rig)
    # delay every camera frame by 3 IMU samples (12 ms of readout latency)
    late = []
    pending = []
    for inp in inputs:
        if isinstance(inp, CameraObservation):
            pending.append([inp, 3])
            continue
        late.append(inp)
        for p in pending:
            p[1] -= 1
        late.extend(p[0] for p in pending if p[1] == 0)
        pending = [p for p in pending if p[1] > 0]
    params = FilterParams.from_rig(thesis_rig, sigma_px=0.42)
    cfg = TrackerConfig(adaptive_pixel_noise=False)
    tr_a, ests_a, _, _ = _run(thesis_rig, inputs=inputs, params=params, config=cfg)
    tr_b, ests_b, _, _ = _run(thesis_rig, inputs=late, params=params, config=cfg)
    assert tr_b.health()["out_of_sequence_applied"] > 100
    ta = {round(e.t_s, 6): e for e in ests_a}
    common = [(ta[round(e.t_s, 6)], e) for e in ests_b if round(e.t_s, 6) in ta and e.t_s > 2.0]
    d = np.linalg.norm(np.array([a.p_C - b.p_C for a, b in common]), axis=1)
    # estimates emitted once a late frame has been applied (2 of every 5 IMU samples here) are the
    # in-order ones; the others lack only the newest correction (12 ms of IMU-only prediction)
    assert np.mean(d < 1e-9) > 0.35
    assert d.max() < 1.5e-3
    _, ep, _ = _errors([e for e in ests_b if e.t_s > 2.0], truth)
    assert rmse(ep) < 1e-3


@pytest.mark.parametrize("name", ["liekf", "mekf", "riekf-indirect", "optical"])
def test_every_filter_tracks(thesis_rig, name):
    tr, ests, truth, _ = _run(thesis_rig, duration=4.0, filter_name=name,
                              params=FilterParams.from_rig(thesis_rig, sigma_px=0.42))
    t, ep, eth = _errors(ests, truth)
    m = t > t[0] + 1.5
    assert rmse(ep[m]) < (1.5e-3 if name == "optical" else 1e-3), name
    assert np.degrees(rmse(eth[m])) < (1.0 if name == "optical" else 0.2), name


def test_unknown_filter_is_refused(thesis_rig):
    with pytest.raises(ValueError, match="unknown filter"):
        Tracker(thesis_rig, "kalman")


def test_failed_initialisations_back_off(thesis_rig):
    """Blobs that never fit the marker model (a calibration target) must not cost an initialisation
    attempt per exposure for ever: after a few failures the attempts are spaced out."""
    data, _ = SensorUnitSim(thesis_rig, "calibration_target", 2, SimOptions()).generate(4.0)
    inputs = to_inputs(decode_bytes(data)[0], thesis_rig)
    tr = Tracker(thesis_rig, "riekf")
    for i in inputs:
        tr.step(i)
    h = tr.health()
    exposures = sum(isinstance(i, CameraObservation) for i in inputs) // 2
    assert not tr.initialized and h["init_failures"] > 5
    assert h["init_failures"] < exposures / 5  # at most one attempt per ~0.1 s once backed off


@pytest.mark.parametrize("rig_rate_hz", [50.0, 12.5])
def test_cameras_at_12_5_hz_keep_one_track_whatever_the_rig_says(thesis_rig, rig_rate_hz):
    """#13: a 1 cm, 7 Hz oscillation seen by 12.5 Hz cameras (thesis 5.3.3). The track must live until
    the next frame can confirm it (80 ms: a fixed 50 mm limit on a track whose velocity is unknown
    was passed after ~52 ms: 250 initialisations and losses in 20 s, 7.6 mm) and start with the
    velocity that two frames and the IMU between them give. The rig's nominal rate is only a hint:
    the same result whether it says 50 or 12.5 Hz, and the mismatch is reported."""
    rig = replace(thesis_rig, camera_rate_hz=rig_rate_hz)
    data, truth = SensorUnitSim(rig, "fast_oscillation", 1, SimOptions(cam_rate_hz=12.5)).generate(8.0)
    inputs = to_inputs(decode_bytes(data)[0], rig)
    tr, ests, _, _ = _run(rig, inputs=inputs)
    h = tr.health()
    assert h["initialisations"] == 1 and h["losses"] == 0, h["lost_reason"]
    assert h["rates"]["camera"]["rate_hz"] == pytest.approx(12.5, rel=1e-3)
    assert h["rates"]["camera"]["mismatch"] is (rig_rate_hz != 12.5)
    assert h["timeouts_s"]["coast"] == pytest.approx(2.5 / 12.5)  # from the measured interval
    t, ep, _ = _errors(ests, truth)
    m = t > t[0] + 2.0
    err_fused = rmse(ep[m])
    # the optical tracker's pose held at the IMU rate (what a 250 Hz reader of it sees)
    _, opt, _, _ = _run(rig, inputs=inputs, filter_name="optical")
    t_opt = np.array([e.t_s for e in opt if e.status == TrackStatus.TRACKING])
    p_opt = np.array([e.p_C for e in opt if e.status == TrackStatus.TRACKING])
    k = np.searchsorted(t_opt, t[m] + 1e-9) - 1
    ok = k >= 0
    T = TruthSeries(truth.t_s, truth.p_C, truth.q_BC).at(t[m][ok])
    err_optical = rmse(T.p_C - p_opt[k[ok]])
    assert err_fused < 1.2e-3 and err_fused < 0.3 * err_optical, (err_fused, err_optical)


def _early(rig, inputs, truth, t0, t1, **tk):
    """The tracker's sigma_px at its first correction and its RMSE (position, attitude) over [t0, t1)."""
    tr = Tracker(rig, "riekf", **tk)
    sigma0, ests = None, []
    for inp in inputs:
        e = tr.step(inp)
        if sigma0 is None and tr.initialized:
            sigma0 = tr.filter.params.sigma_px
        if e is not None:
            ests.append(e)
    t, ep, eth = _errors(ests, truth)
    w = (t - truth.t_s[0] >= t0) & (t - truth.t_s[0] < t1)
    return sigma0, rmse(ep[w]), rmse(eth[w]), ests


def test_pixel_noise_is_the_data_s_from_the_first_correction(thesis_rig, shared_dir):
    """The pixel-noise estimate is seeded by the initialisation's own pose fits (their residual over
    2n - 6 dof), so the filter does not run its first ~0.7 s on the rig's tuning (10.6 px, 25 x the
    sample's noise) and its first seconds are as accurate as the plain EKF's told the true noise
    (bench/plain_ekf.py; before the seed: 0.63 mm / 0.25 deg against its 0.41 mm / 0.10 deg over
    0.5-2 s of the independent sample)."""
    from bench.plain_ekf import PlainConfig, replay_plain

    data = (shared_dir / "samples" / "freehand-20s.bin").read_bytes()
    truth = TruthSeries.from_csv(shared_dir / "samples" / "freehand-20s.truth.csv")
    sigma_true = float(np.sqrt(0.3 ** 2 + 1 / 12))
    frames, _ = decode_bytes(data)
    sigma0, e_p, e_th, _ = _early(thesis_rig, to_inputs(frames, thesis_rig), truth, 0.5, 2.0)
    # one exposure (10 dof) seeds it: sigma within about +-45 % at 95 %; before the seed it was 25 x
    assert abs(sigma0 / sigma_true - 1.0) < 0.4
    plain, _ = replay_plain(data, thesis_rig, PlainConfig(sigma_px=sigma_true))
    _, pp, pth = _errors(plain, truth)
    tp = np.array([e.t_s for e in plain]) - truth.t_s[0]
    w = (tp >= 0.5) & (tp < 2.0)
    assert e_p < 1.1 * rmse(pp[w]) and e_th < 1.1 * rmse(pth[w])


@pytest.mark.parametrize("opt", [dict(pixel_noise_px=0.6), dict(pixel_quantum_px=1.0 / 16.0, pixel_noise_px=0.15)])
def test_seeded_pixel_noise_on_other_noise_levels(thesis_rig, opt):
    """The seed follows the data, not our default: 0.6 px then whole pixels (0.67 px effective), and
    0.15 px at the wire's 1/16 px (0.15 px: below the whole-pixel floor, which must not apply)."""
    o = SimOptions(**opt)
    sigma_true = float(np.sqrt(o.pixel_noise_px ** 2 + o.pixel_quantum_px ** 2 / 12))
    data, truth = SensorUnitSim(thesis_rig, "freehand", 8, o).generate(2.0)
    frames, _ = decode_bytes(data)
    sigma0, e_p, _, _ = _early(thesis_rig, to_inputs(frames, thesis_rig), truth, 0.5, 2.0)
    assert abs(sigma0 / sigma_true - 1.0) < 0.4
    assert e_p < 1.5e-3 * sigma_true / 0.42


def _pose_nees_per_dof(ests, truth, t_from):
    """Mean over estimates after ``t_from`` of ``e^T P_pose^-1 e / 6`` (``e = [dp_C, dtheta_C]``)."""
    t, ep, eth = _errors(ests, truth)
    w = t - truth.t_s[0] >= t_from
    P = np.array([e.P_pose for e in ests])[w]
    e = np.concatenate([ep[w], eth[w]], axis=1)
    return float(np.mean(np.einsum("ni,ni->n", e, np.linalg.solve(P, e[:, :, None])[:, :, 0]))) / 6.0


def test_a_rig_tuned_3x_below_the_real_pixel_noise_does_not_make_the_filter_overconfident(thesis_rig):
    """Rig nominal values are hints: with the rig's pixel tuning 3x below the data's noise the
    estimate follows the data (the rig's value is a prior, not the ceiling), and the reported pose
    covariance is consistent with the errors against truth (NEES per dof near 1). Holding the
    estimate at the rig's value (the old ceiling, reproduced by ``noise_ceiling_px``) leaves the
    filter overconfident by about the square of the factor."""
    o = SimOptions(pixel_noise_px=0.6)
    sigma_true = float(np.sqrt(o.pixel_noise_px ** 2 + o.pixel_quantum_px ** 2 / 12))  # whole pixels
    tuning = sigma_true / 3.0
    rig = replace(thesis_rig, filter=replace(thesis_rig.filter,
                                             pixel_noise_px_rtHz=tuning / np.sqrt(thesis_rig.camera_rate_hz)))
    assert FilterParams.from_rig(rig).sigma_px == pytest.approx(tuning)
    data, truth = SensorUnitSim(rig, "freehand", 5, o).generate(6.0)
    frames, _ = decode_bytes(data)
    inputs = to_inputs(frames, rig)
    tr, ests, _, _ = _run(rig, inputs=inputs)
    assert tr.status == TrackStatus.TRACKING
    assert tr.health()["sigma_px"] == pytest.approx(sigma_true, rel=0.15)  # the data's, not the rig's
    nees = _pose_nees_per_dof(ests, truth, 2.0)
    capped, ests_c, _, _ = _run(rig, inputs=inputs, config=TrackerConfig(noise_ceiling_px=tuning))
    assert capped.health()["sigma_px"] == pytest.approx(tuning)
    nees_capped = _pose_nees_per_dof(ests_c, truth, 2.0)
    print(f"sigma {tr.health()['sigma_px']:.3f} px (true {sigma_true:.3f}); NEES/dof {nees:.2f}, held at the rig tuning {nees_capped:.2f}")
    assert 0.4 < nees < 2.0 and nees_capped > 4.0, (nees, nees_capped)
