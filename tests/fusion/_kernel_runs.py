"""Runs that exercise every path of the compiled kernels, for ``test_kernels_nojit.py``.

``python _kernel_runs.py INPUTS.npz OUT.npz`` (run with ``NUMBA_DISABLE_JIT=1`` by the test) replays
the recorded inputs through every filter and writes every number the runs produce; the test does
the same in-process with the compiled kernels and compares. Paths: linear and zero-order input
hold, sub-steps (dropped samples), frames between IMU samples (``propagate_to``), per-camera and
joint updates, large first corrections (reset Jacobian), a non-finite blob, a single-marker camera,
time-offset states (one shared, one per camera),
gating predictions and covariance views, a gap, reordered samples, coasting without input, a late
frame, a refused update, snapshot/restore, a parameter swap, indirect point updates, and the
camera projection with distortion.
"""
from __future__ import annotations

import dataclasses
import sys

import numpy as np

from fusion import _track_kernels, camera, so3
from fusion.indirect import IndirectRIEKF
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample, NavState

FILTERS = (RIEKF, LIEKF, MEKF, IndirectRIEKF)
DIST = np.array([-0.21, 0.09, 0.0012, -0.0009, -0.02])


def inputs(rig, seconds: float = 0.6) -> dict:
    """Simulated inputs (IMU, camera frames, a start state with a large error) as arrays."""
    from _fusion_traj import Trajectory, offset_state, simulate

    rng = np.random.default_rng(21)
    data = simulate(rig, Trajectory.random(rng), seconds, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)
    imu = [ev for ev in data.events if isinstance(ev, ImuSample)]
    x0 = offset_state(data.truth[0], dp=(0.01, -0.008, 0.01), dth_deg=(4.0, -2.0, 3.0))
    frames = [ev for ev in data.events if not isinstance(ev, ImuSample)]
    order = [i for i, ev in enumerate(data.events) if not isinstance(ev, ImuSample)]
    return {
        "t_imu": np.array([s.t_s for s in imu]), "w": np.array([s.omega_B_rad_s for s in imu]),
        "a": np.array([s.a_B_m_s2 for s in imu]),
        "x0": np.r_[x0.p_C, x0.v_C, x0.q_BC, x0.a_b_B_m_s2, x0.w_b_B_rad_s],
        "f_t": np.array([f[1] for f in frames]), "f_cam": np.array([f[2] for f in frames]),
        "f_uv": np.array([f[3] for f in frames]), "f_idx": np.array([f[4] for f in frames]),
        # how many IMU samples precede each frame in the event order
        "f_after": np.array([sum(1 for ev in data.events[:i] if isinstance(ev, ImuSample)) for i in order]),
        "truth_m_C": np.array([data.truth_at(f[1]).p_C for f in frames]),
        "truth_q": np.array([data.truth_at(f[1]).q_BC for f in frames]),
    }


def _nav(v) -> NavState:
    return NavState(v[0:3].copy(), v[3:6].copy(), v[6:10].copy(), v[10:13].copy(), v[13:16].copy())


def _record(out: dict, key: str, f) -> None:
    s = f.state
    out[key + ".x"] = np.r_[s.p_C, s.v_C, s.q_BC, s.a_b_B_m_s2, s.w_b_B_rad_s, f.t_s]
    out[key + ".P"] = f.P
    out[key + ".n"] = np.array([f.n_predict, f.n_correct, f.n_out_of_order, f.n_late, f.n_gaps, f.n_no_input,
                                f.n_bad_update], dtype=float)


def _gating(out: dict, key: str, f, cam: int) -> None:
    uv, H, depth = f.predict_markers(cam)
    out[key + ".uv"], out[key + ".H"], out[key + ".depth"] = uv, H, depth
    out[key + ".S"] = f.innovation_cov(cam)
    out[key + ".pose"] = f.pose_covariance()
    out[key + ".common"] = f.covariance_common()


def run_with_corrections(rig, d: dict, F, hold: str, out: dict, time_offset: bool = False) -> None:
    f = F(rig, FilterParams.from_rig(rig, sigma_px=0.5, input_hold=hold, estimate_time_offset=time_offset))
    key = f"{F.name}.{hold}" + (f".td{f.n_time_offsets}" if time_offset else "")
    f.initialize(d["t_imu"][0], _nav(d["x0"]))
    rng = np.random.default_rng(3)
    nis = []
    fi = 0
    nf = len(d["f_t"])
    for k in range(len(d["t_imu"])):
        pending = []
        while fi < nf and d["f_after"][fi] <= k:
            pending.append(fi)
            fi += 1
        if pending:  # one exposure: joint update every other sample, else per camera
            t = d["f_t"][pending[0]]
            t_c = t + 0.0013 if k % 3 == 0 else t  # off the IMU sample: propagate_to, then the rest
            f.propagate_to(t_c)
            obs = [(int(d["f_cam"][i]), d["f_uv"][i], d["f_idx"][i]) for i in pending]
            if k % 2 and len(obs) == 2:
                if k % 5 == 0:  # a non-finite blob and a single-marker camera
                    obs = [(obs[0][0], np.r_[obs[0][1][:1], [[np.nan, 1.0]]], obs[0][2][:2]),
                           (obs[1][0], obs[1][1][[2]], obs[1][2][[2]])]
                nis.append(f.correct_frame(t_c, obs).nis)
            else:
                for c, uv, idx in obs:
                    perm = rng.permutation(len(idx))
                    nis.append(f.correct(t_c, c, uv[perm], idx[perm]).nis)
        if time_offset and k % 40 == 20:  # frames without motion to see the offset by, then with
            f.set_time_offset_observable(k % 80 != 20)
        if k % 7 == 3:
            continue  # a dropped sample: an 8 ms interval, integrated in two sub-steps
        f.propagate(ImuSample(d["t_imu"][k], d["w"][k], d["a"][k]))
        if k % 50 == 0:
            _gating(out, f"{key}.{k}", f, k // 50 % 2)
    out[key + ".nis"] = np.array(nis)
    _record(out, key, f)
    if time_offset:
        out[key + ".td"] = np.r_[f.time_offset_s, f.time_offset_std_s, f.n_time_offset_clipped]
    out[key + ".Phi"], out[key + ".Qd"] = f.discretise(0.004)
    out[key + ".A"] = f.A_matrix()


def run_time_handling(rig, d: dict, F, out: dict) -> None:
    f = F(rig, FilterParams.from_rig(rig, sigma_px=0.5))
    key = f"{F.name}.time"
    t0 = d["t_imu"][0]
    imus = [ImuSample(d["t_imu"][k], d["w"][k], d["a"][k]) for k in range(40)]
    f.initialize(t0, _nav(d["x0"]))
    f.propagate_to(t0 + 0.002)  # nothing held yet: coasts
    for s in imus[:10]:
        f.propagate(s)
    f.propagate(imus[5])  # out of order
    f.propagate(imus[9])  # same time: nothing to integrate
    f.propagate(ImuSample(imus[9].t_s + 0.7, imus[9].omega_B_rad_s, imus[9].a_B_m_s2))  # a gap
    for s in imus[10:20]:
        f.propagate(ImuSample(s.t_s + 0.7, s.omega_B_rad_s, s.a_B_m_s2))
    uv = f.measure(f.state, 0)
    out[key + ".late"] = np.array([f.correct(f.t_s - 0.01, 0, uv, np.arange(4)).n_used])
    out[key + ".refused"] = np.array([f._update(np.ones((2, 6)), np.zeros(2), -np.eye(2) * 1e9) is None])
    snap = f.snapshot()
    f.correct(f.t_s, 1, f.measure(f.state, 1) + 3.0, np.arange(4))
    _record(out, key + ".moved", f)
    f.restore(snap)
    f.params = f.params.with_(sigma_px=0.8, xi_a=3 * f.params.xi_a)
    for s in imus[20:30]:
        f.propagate(ImuSample(s.t_s + 0.7, s.omega_B_rad_s, s.a_B_m_s2))
    f.correct(f.t_s, 1, f.measure(f.state, 1) + 0.5, np.arange(4))
    _record(out, key, f)


def run_points(rig, d: dict, out: dict) -> None:
    f = IndirectRIEKF(rig, FilterParams.from_rig(rig, sigma_px=0.5))
    f.initialize(d["t_imu"][0], _nav(d["x0"]))
    rng = np.random.default_rng(5)
    fi, done, nis = 0, set(), []
    for k in range(len(d["t_imu"])):
        while fi < len(d["f_t"]) and d["f_after"][fi] <= k:
            t = float(d["f_t"][fi])
            if t not in done:
                done.add(t)
                R = so3.quat_to_rot(d["truth_q"][fi])
                m_C = d["truth_m_C"][fi] + f.markers_B_m @ R.T + rng.normal(0, 3e-4, (4, 3))
                L = rng.normal(0, 1e-4, (4, 3, 3))
                cov = L @ L.transpose(0, 2, 1) + 1e-8 * np.eye(3)
                if len(done) % 4 == 0:
                    m_C[1] = np.nan  # one point not used
                nis.append(f.correct_points(t, m_C, cov, np.arange(4)).nis)
            fi += 1
        f.propagate(ImuSample(d["t_imu"][k], d["w"][k], d["a"][k]))
    out["points.nis"] = np.array(nis)
    _record(out, "points", f)
    out["points.m_C"], out["points.H"] = f.predict_points()


def run_camera(rig, out: dict) -> None:
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-0.3, 0.3, 30), rng.uniform(-0.2, 0.2, 30), rng.uniform(0.5, 1.4, 30)]
    for i, c in enumerate(rig.cameras):
        c = dataclasses.replace(c, dist=DIST * (1 + 0.1 * i))
        uv, J, z = camera.project_with_jacobian(c, X)
        out[f"cam{i}.uv"], out[f"cam{i}.J"], out[f"cam{i}.z"] = uv, J, z
        out[f"cam{i}.uv_Ci"] = camera.project_Ci(c, X)


def run_track_kernels(rig, d: dict, F, out: dict) -> None:
    """The tracker's fused calls (fusion._track_kernels): propagate_pose, gate_blobs, post_fit_ss."""
    f = F(rig, FilterParams.from_rig(rig, sigma_px=0.5))
    key = f"{F.name}.track"
    f.initialize(d["t_imu"][0], _nav(d["x0"]))
    g = F(rig, FilterParams.from_rig(rig, sigma_px=0.5))  # gate_blobs then correct_post_fit_gated
    g.initialize(d["t_imu"][0], _nav(d["x0"]))
    poses, gates, fits, gated = [], [], [], []
    o = np.empty(52)
    fi, nf = 0, len(d["f_t"])
    for k in range(len(d["t_imu"])):
        while fi < nf and d["f_after"][fi] <= k:
            cam, uv, idx = int(d["f_cam"][fi]), d["f_uv"][fi], d["f_idx"][fi]
            blobs = np.ascontiguousarray(np.r_[uv, uv[:1] + 1.0])  # a spurious blob near marker 0
            f.propagate_to(d["f_t"][fi])
            d2, matching, spd, bi, mj, rej, dv = f.gate_blobs(cam, blobs, 13.8)
            gates.append(np.r_[d2.ravel(), matching, spd, len(bi)])
            f.correct(d["f_t"][fi], cam, uv, idx)
            fits.append(f.post_fit_ss(cam, uv, idx))
            g.propagate_to(d["f_t"][fi])
            g.gate_blobs(cam, blobs, 13.8)
            gated.append(_track_kernels.correct_post_fit_gated(
                g._spec, g._buf, g._cfg, g._cams, cam, g.markers_B_m, np.ascontiguousarray(idx, dtype=np.int64),
                np.ascontiguousarray(uv, dtype=np.float64), g._Hs_ws, g._y_ws, g._uvh_ws, g._depth_ws, g._r_px,
                np.zeros((0, 0)), g._ws_upd, 1e3 / rig.cameras[cam].fx))
            fi += 1
        f.propagate_pose(ImuSample(d["t_imu"][k], d["w"][k], d["a"][k]), o)
        g.propagate(ImuSample(d["t_imu"][k], d["w"][k], d["a"][k]))
        poses.append(o.copy())
    out[key + ".gated"] = np.array(gated, dtype=float)
    out[key + ".gated.x"] = g._buf.copy()
    out[key + ".pose"] = np.array(poses)
    out[key + ".gate"] = np.concatenate(gates)
    out[key + ".fit"] = np.array(fits, dtype=float)


def run_all(rig, d: dict) -> dict:
    out: dict = {}
    for F in FILTERS:
        for hold in ("linear", "zoh"):
            run_with_corrections(rig, d, F, hold, out)
    for F in (RIEKF, LIEKF, MEKF):
        run_time_handling(rig, d, F, out)
        run_with_corrections(rig, d, F, "linear", out, time_offset=True)  # one shared time offset
    # one time offset per camera (the rig's offsets differ)
    cams = tuple(dataclasses.replace(c, time_offset_s=0.002 * i) for i, c in enumerate(rig.cameras))
    run_with_corrections(dataclasses.replace(rig, cameras=cams), d, RIEKF, "zoh", out, time_offset=True)
    run_points(rig, d, out)
    run_camera(rig, out)
    for F in (RIEKF, MEKF):
        run_track_kernels(rig, d, F, out)
    return out


if __name__ == "__main__":
    from rig.io import default_rig

    data = dict(np.load(sys.argv[1]))
    np.savez(sys.argv[2], **run_all(default_rig(), data))
