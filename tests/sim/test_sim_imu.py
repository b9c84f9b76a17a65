"""The simulated IMU against first principles: strapdown integration reproduces the truth."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rig.imu import counts_to_physical
from sensor.decoder import decode_bytes
from sensor.frames import ImuFrame
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim

from _sim_helpers import attitude_error_rad, strapdown

T0, T1 = 2.0, 4.0  # integration window (s since the start): both scenarios are moving then


def _window(truth, rig):
    t_rel = truth.t_s - truth.t_s[0]
    return np.nonzero((t_rel >= T0 - 1e-9) & (t_rel <= T1 + 1e-9))[0]


def _integrate(truth, rig, omega, f, idx):
    i0 = idx[0]
    j, p, v, q = strapdown(truth.t_s[idx], omega[idx], f[idx], truth.p_C[i0], truth.v_C[i0], truth.q_BC[i0],
                     rig.gravity_C_m_s2)
    return idx[j], p, v, q


@pytest.mark.parametrize("scenario", ["freehand", "fast_oscillation"])
def test_strapdown_of_ideal_imu_reproduces_truth(scenario, thesis_rig):
    """No noise, no bias, unrounded counts: the IMU alone must carry the truth trajectory.
    A sign or frame error in gravity, the specific force or omega gives metres, not microns."""
    data, truth = SensorUnitSim(thesis_rig, scenario, 4, SimOptions.ideal()).generate(T1 + 0.5)
    omega, f = counts_to_physical(thesis_rig.imu, truth.gyro_counts, truth.accel_counts)
    idx = _window(truth, thesis_rig)
    idx, p, v, q = _integrate(truth, thesis_rig, omega, f, idx)
    e_p = np.linalg.norm(p - truth.p_C[idx], axis=1).max()
    e_q = attitude_error_rad(q, truth.q_BC[idx]).max()
    assert e_p < 2e-5, e_p  # measured: 0.3 um (freehand), 2.6 um (7 Hz oscillation; RK4 step error)
    assert e_q < 1e-6, e_q  # measured: 8e-8 rad
    # and the motion is real: a wrong gravity sign would be off by g T^2 / 2 ~ 20 m
    assert np.ptp(truth.p_C[idx], axis=0).max() > 0.005


@pytest.mark.parametrize("scenario", ["freehand", "fast_oscillation"])
def test_strapdown_of_quantised_wire_counts(scenario, thesis_rig):
    """Same with the int16 counts from the wire. Rounding error is uniform (+-1/2 LSB, std
    LSB/sqrt(12)) and white here (the signals move by many LSB per sample), so over N steps:
    sigma_p(accel) = s_a dt^2 sqrt(N^3/3), sigma_p(gyro) = g s_w dt^(1/2) ... = g q T^(5/2)/sqrt(20)
    with q = s_w sqrt(dt). The bound is 5 sigma of their sum, per axis, on the norm."""
    rig = thesis_rig
    data, truth = SensorUnitSim(rig, scenario, 4, SimOptions.ideal()).generate(T1 + 0.5)
    frames, stats = decode_bytes(data)
    imu = [fr for fr in frames if isinstance(fr, ImuFrame)]
    assert stats.dropped_total == 0 and len(imu) == len(truth)
    g = np.array([fr.gyro for fr in imu], float)
    a = np.array([fr.accel for fr in imu], float)
    assert np.all(np.abs(g - truth.gyro_counts) <= 0.5) and np.all(np.abs(a - truth.accel_counts) <= 0.5)
    omega, f = counts_to_physical(rig.imu, g, a)
    idx = _window(truth, rig)
    idx, p, v, q = _integrate(truth, rig, omega, f, idx)
    dt, T = 1.0 / rig.imu.rate_hz, T1 - T0
    N = round(T / dt)
    s_a = rig.imu.accel_lsb_m_s2 / np.sqrt(12) * np.abs(rig.imu.accel_A).sum(axis=1).max()
    s_w = rig.imu.gyro_lsb_rad_s / np.sqrt(12)
    sig_p = np.hypot(s_a * dt ** 2 * np.sqrt(N ** 3 / 3.0),
                     9.81 * s_w * np.sqrt(dt) * T ** 2.5 / np.sqrt(20.0))
    e_p = np.linalg.norm(p - truth.p_C[idx], axis=1).max()
    e_q = attitude_error_rad(q, truth.q_BC[idx]).max()
    assert e_p < 5 * sig_p * np.sqrt(3), (e_p, sig_p)  # sig_p ~ 0.8 mm; measured 0.4 / 0.9 mm
    assert e_q < 5 * s_w * dt * np.sqrt(N) * np.sqrt(3), e_q


def test_noise_and_bias_statistics(thesis_rig):
    rig = thesis_rig
    n = rig.imu.noise
    data, truth = SensorUnitSim(rig, "static", 11).generate(40.0)
    omega, f = counts_to_physical(rig.imu, truth.gyro_counts, truth.accel_counts)
    ra = f - (truth.f_B + truth.b_a)
    rw = omega - (truth.omega_B + truth.b_w)
    sa, sw = n.accel_white_m_s2_rtHz * np.sqrt(rig.imu.rate_hz), n.gyro_white_rad_s_rtHz * np.sqrt(rig.imu.rate_hz)
    assert np.allclose(ra.std(axis=0), sa, rtol=0.04) and np.allclose(rw.std(axis=0), sw, rtol=0.04)
    assert np.all(np.abs(ra.mean(axis=0)) < 5 * sa / np.sqrt(len(ra)))
    assert np.all(np.abs(np.corrcoef(ra[:-1, 0], ra[1:, 0])[0, 1]) < 0.05)  # white
    # bias random walk: increments with std density * sqrt(dt)
    dt = 1.0 / rig.imu.rate_hz
    assert np.allclose(np.diff(truth.b_a, axis=0).std(axis=0), n.accel_bias_walk_m_s3_rtHz * np.sqrt(dt), rtol=0.04)
    assert np.allclose(np.diff(truth.b_w, axis=0).std(axis=0), n.gyro_bias_walk_rad_s2_rtHz * np.sqrt(dt), rtol=0.04)
    # a drawn initial bias at a realistic scale
    assert 0.002 < np.linalg.norm(truth.b_a[0]) < 0.1 and 0.0003 < np.linalg.norm(truth.b_w[0]) < 0.015
    # the in-run bias is on top of the rig calibration: at rest, f_B = -R^T g exactly
    assert np.allclose(np.linalg.norm(truth.f_B, axis=1), 9.81)


def test_bias_options(thesis_rig):
    opt = SimOptions(accel_bias0_m_s2=(0.02, -0.015, 0.03), gyro_bias0_rad_s=(0.004, -0.003, 0.002), bias_walk=False,
                     imu_noise=False)
    _, tr = SensorUnitSim(thesis_rig, "static", 0, opt).generate(1.0)
    assert np.allclose(tr.b_a, [0.02, -0.015, 0.03]) and np.allclose(tr.b_w, [0.004, -0.003, 0.002])
    omega, f = counts_to_physical(thesis_rig.imu, tr.gyro_counts, tr.accel_counts)
    assert np.allclose(f - tr.f_B, tr.b_a, atol=1e-12) and np.allclose(omega, tr.b_w, atol=1e-12)
    _, tr0 = SensorUnitSim(thesis_rig, "static", 0, SimOptions(bias=False)).generate(1.0)
    assert np.all(tr0.b_a == 0) and np.all(tr0.b_w == 0)


def test_counts_go_through_the_inverse_calibration(thesis_rig):
    """A rig with misalignment, gyro calibration bias and g-sensitivity: the host's forward
    calibration of the simulated counts must give back the measured physical values."""
    imu = replace(thesis_rig.imu,
                  accel_A=np.array([[1.01, 0.02, -0.01], [0.0, 0.98, 0.03], [0.01, -0.02, 1.02]]),
                  gyro_bias_rad_s=np.array([0.01, -0.02, 0.005]),
                  gyro_g_sensitivity_rad_s_per_m_s2=np.array([[1e-3, 0, 2e-4], [0, -5e-4, 0], [3e-4, 0, 1e-3]]))
    rig = replace(thesis_rig, imu=imu)
    _, tr = SensorUnitSim(rig, "freehand", 2, SimOptions.ideal()).generate(2.0)
    omega, f = counts_to_physical(imu, tr.gyro_counts, tr.accel_counts)
    assert np.allclose(f, tr.f_B, atol=1e-10) and np.allclose(omega, tr.omega_B, atol=1e-12)
    # the raw counts really differ from those of the plain rig (the calibration was applied)
    _, tr_plain = SensorUnitSim(thesis_rig, "freehand", 2, SimOptions.ideal()).generate(2.0)
    assert np.abs(tr.gyro_counts - tr_plain.gyro_counts).max() > 5
