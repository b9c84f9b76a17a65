"""The viser 3D view (through the console at ``/view3d/``): the rig, the estimate, its uncertainty, the blobs.

Scene tree (world = the reference camera frame ``C``; up is ``-y`` since gravity
``g_C`` points along ``+y`` for a level camera)::

    /C                    axes of C
    /C/cam{i}             frustum of camera i at its calibrated pose (R_C_Ci = R_Ci_C^-1, centre)
    /C/unit               Sensor Unit body frame B at the estimate (p_C, q_BC)
    /C/unit/markers       marker model m_B (rig) -- drawn in B, so at the estimated pose
    /C/ellipsoid          3-sigma position ellipsoid (eigen-decomposition of P_pose[:3, :3])
    /C/trail              the last seconds of positions, fading with age
    /C/rays/cam{i}        measured blobs back-projected as rays (fusion.camera.rays_C)

The view owns no filter state: its own thread reads :meth:`Runtime.snapshot` and
the pose history at ``rate_hz`` (30 Hz) and pushes the changes in one viser
``atomic()`` batch. The GUI panel has a status line and live uPlot charts (bias
estimates, position, NIS with its chi-square bound, frame and pose rates),
refreshed at a few hertz.

Read-only by design: viser has no notion of a credential, so the view has no control
widgets (filter, reset and scenario are on the console page, behind the operator role),
binds to loopback and reaches browsers only through the console's ``/view3d/`` (viewer
role, :mod:`server.routes.view3d`). Nothing a viser client sends can change the tracker.

Lazy imports (deliberate, start time): viser when the 3D view starts (``--viser-port off`` never
imports it).
"""
from __future__ import annotations

import contextlib
import math
import io
import threading
import time
from collections import deque

import numpy as np

from fusion import so3
from fusion.camera import rays_C

TRAIL_S = 3.0
PLOT_S = 10.0
PLOT_POINTS = 400
PLOT_EVERY = 6  # plot refresh every N scene updates (5 Hz at 30 Hz)
RAY_MARGIN_M = 0.25


def ellipsoid_axes(P_pp: np.ndarray, n_sigma: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz, semi-axes)`` of the ``n_sigma`` ellipsoid of a 3x3 covariance (a proper rotation)."""
    P = 0.5 * (np.asarray(P_pp, dtype=float) + np.asarray(P_pp, dtype=float).T)
    w, V = np.linalg.eigh(P)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return so3.rot_to_quat(V), n_sigma * np.sqrt(np.clip(w, 0.0, None))


def fading_trail(p: np.ndarray, bg=(245, 245, 245), fg=(20, 90, 200)) -> tuple[np.ndarray, np.ndarray]:
    """Segments ``(n-1, 2, 3)`` through ``p`` and colours fading from ``bg`` (oldest) to ``fg``."""
    seg = np.stack([p[:-1], p[1:]], axis=1)
    a = np.linspace(0.0, 1.0, len(p))[:, None]
    col = (1 - a) * np.asarray(bg, float) + a * np.asarray(fg, float)
    cseg = np.stack([col[:-1], col[1:]], axis=1).astype(np.uint8)
    return seg, cseg


class View3D:
    """A viser server drawing snapshots of a :class:`server.runtime.Runtime`."""

    def __init__(self, runtime, host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 30.0):
        self.runtime = runtime
        self.host = host
        self.requested_port = port
        self.rate_hz = float(rate_hz)
        self.server = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rig = None
        self.updates = 0
        self.last_error: str | None = None

    @property
    def port(self) -> int | None:
        return self.server.get_port() if self.server is not None else None

    # -- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        import viser

        # viser prints a banner (and takes the next port when this one is busy; 0 = any free port);
        # the console prints its own URLs with the port actually bound
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host=self.host, port=self.requested_port, label="oitrack",
                                            verbose=False)
        self.server.scene.set_up_direction("-y")
        # start the viewer behind and above the cameras, looking at the working volume
        self.server.initial_camera.position = (0.35, -0.45, -0.55)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.6)
        self._build_gui()
        self._build_rig(self.runtime.rig)
        self._thread = threading.Thread(target=self._run, name="oitrack-view3d", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._thread = None
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
        self.server = None

    # -- scene ----------------------------------------------------------------------------------

    def _build_rig(self, rig) -> None:
        sc = self.server.scene
        self._rig = rig
        sc.add_frame("/C", axes_length=0.05, axes_radius=0.002)
        for i, cam in enumerate(rig.cameras):
            fov = 2.0 * np.arctan2(cam.height / 2.0, cam.fy)
            R_C_Ci = np.linalg.inv(cam.R_Ci_C)
            sc.add_camera_frustum(f"/C/cam{i}", fov=float(fov), aspect=cam.width / cam.height, scale=0.08,
                                  thickness=0.002, color=(40, 40, 40) if i == 0 else (120, 60, 160),
                                  wxyz=so3.rot_to_quat(R_C_Ci), position=cam.center_C_m)
            sc.add_label(f"/C/cam{i}/label", cam.name or f"camera {i}", position=(0.0, -0.03, 0.0))
        self._unit = sc.add_frame("/C/unit", axes_length=0.03, axes_radius=0.0015, visible=False)
        m_B = rig.unit.markers_B_m
        self._markers = sc.add_point_cloud("/C/unit/markers", points=m_B.astype(np.float32),
                                           colors=(230, 40, 40), point_size=0.006, point_shape="circle")
        self._ellipsoid = sc.add_icosphere("/C/ellipsoid", radius=1.0, color=(250, 160, 30), subdivisions=2,
                                           wireframe=True, opacity=0.5, visible=False)
        self._trail = None
        self._rays: dict[int, object] = {}
        # every other body of the rig (tools, the reference) with its markers, and every tip
        self._bodies: dict[str, object] = {}
        self._tips: dict[str, object] = {}
        for k, t in enumerate(rig.tools):
            ref = t.name == rig.reference
            fr = sc.add_frame(f"/C/tools/t{k}", axes_length=0.06 if ref else 0.03, axes_radius=0.002 if ref else 0.0015,
                              visible=False)
            sc.add_point_cloud(f"/C/tools/t{k}/markers", points=np.asarray(t.markers_T_m, np.float32),
                               colors=(40, 120, 230) if ref else (40, 170, 90), point_size=0.006, point_shape="circle")
            sc.add_label(f"/C/tools/t{k}/label", f"{t.name} (reference)" if ref else t.name, position=(0.0, -0.03, 0.0))
            self._bodies[t.name] = fr
        for b in rig.bodies:
            if b.tip_X_m is not None:
                self._tips[b.name] = sc.add_icosphere(f"/C/tips/{len(self._tips)}", radius=1.0, color=(200, 30, 160),
                                                      subdivisions=2, opacity=0.6, visible=False)

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.gui_status = gui.add_markdown("**oitrack** starting ...")
        x = np.zeros(2)
        xs = {"x": {"time": False}}
        with gui.add_folder("Plots"):
            self.gui_pos = gui.add_uplot((x, x, x, x), ({"label": "t (s)"}, {"label": "x mm", "stroke": "red"},
                                         {"label": "y mm", "stroke": "green"}, {"label": "z mm", "stroke": "blue"}),
                                         title="position minus its mean (mm)", scales=xs, aspect=2.0)
            self.gui_ba = gui.add_uplot((x, x, x, x), ({"label": "t (s)"}, {"label": "x", "stroke": "red"},
                                        {"label": "y", "stroke": "green"}, {"label": "z", "stroke": "blue"}),
                                        title="accel bias (mm/s^2)", scales=xs, aspect=2.0)
            self.gui_bw = gui.add_uplot((x, x, x, x), ({"label": "t (s)"}, {"label": "x", "stroke": "red"},
                                        {"label": "y", "stroke": "green"}, {"label": "z", "stroke": "blue"}),
                                        title="gyro bias (mrad/s)", scales=xs, aspect=2.0)
            self.gui_nis = gui.add_uplot((x, x, x), ({"label": "t (s)"}, {"label": "NIS", "stroke": "black"},
                                         {"label": "95 % bound", "stroke": "orange", "dash": (6, 4)}),
                                         title="NIS vs chi-square 95 %", scales=xs, aspect=2.0)
            self.gui_rates = gui.add_uplot((x, x, x, x), ({"label": "t (s)"}, {"label": "IMU", "stroke": "black"},
                                           {"label": "cameras", "stroke": "purple"},
                                           {"label": "poses", "stroke": "teal", "dash": (4, 3)}),
                                           title="rates (Hz, device time)", scales=xs, aspect=2.0)
        self._rates: deque = deque(maxlen=int(PLOT_S * self.rate_hz / PLOT_EVERY) + 1)

    # -- update thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.update()
            except Exception as e:  # noqa: BLE001 - drawing must never stop (a client gone mid-update)
                self.last_error = f"{type(e).__name__}: {e}"
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0
            if self._stop.wait(delay):
                break

    def update(self) -> None:
        """Draw one snapshot (called by the update thread; callable directly in tests)."""
        snap = self.runtime.snapshot()
        server = self.server
        if server is None:
            return
        if snap.rig is not self._rig:  # a new calibration: redraw the rig
            self.server.scene.reset()
            self._build_rig(snap.rig)
        sc = server.scene
        with server.atomic():
            pub = snap.latest
            e = pub.est if pub is not None else None
            if e is not None and np.isfinite(e.p_C).all():  # (NaN: only tools tracked so far)
                self._unit.position = np.asarray(e.p_C, float)
                self._unit.wxyz = np.asarray(e.q_BC, float)
                self._unit.visible = True
                wxyz, axes = ellipsoid_axes(np.asarray(e.P_pose)[:3, :3])
                self._ellipsoid.position = np.asarray(e.p_C, float)
                self._ellipsoid.wxyz = wxyz
                self._ellipsoid.scale = tuple(float(max(a, 1e-5)) for a in axes)
                self._ellipsoid.visible = True
                h = self.runtime.history.last(TRAIL_S, fields=("p_C",))
                p = h["p_C"][:: max(1, len(h["p_C"]) // 150)]
                p = p[np.isfinite(p).all(axis=1)]  # (the unit has no pose while only tools were tracked)
                if len(p) >= 2:
                    seg, col = fading_trail(p)
                    self._trail = sc.add_line_segments("/C/trail", seg, col, thickness=0.0015)
            else:
                self._unit.visible = False
                self._ellipsoid.visible = False
            if e is not None:
                self._draw_bodies(e)
            else:
                for h in (*self._bodies.values(), *self._tips.values()):
                    h.visible = False
            self._draw_rays(snap)
        self._status_line(snap)
        self.updates += 1
        if self.updates % PLOT_EVERY == 1:
            self._plots(snap)

    def _draw_bodies(self, e) -> None:
        """Every tool (the reference too) at its pose in C, hidden while it has none; every tip as a
        sphere of its 95 % radius (at least 1 mm, to stay visible)."""
        for b in e.bodies:
            h = self._bodies.get(b.name)
            has_pose = bool(np.isfinite(b.p_C).all() and np.isfinite(b.q_XC).all())
            if h is not None:
                if has_pose:
                    h.position = np.asarray(b.p_C, float)
                    h.wxyz = np.asarray(b.q_XC, float)
                h.visible = has_pose
            tip = self._tips.get(b.name)
            if tip is not None:
                ok = has_pose and b.tip_C is not None and bool(np.isfinite(b.tip_C.p_F).all())
                if ok:
                    tip.position = np.asarray(b.tip_C.p_F, float)
                    r = float(b.tip_C.r95_m) if math.isfinite(b.tip_C.r95_m) else 1e-3
                    tip.scale = (max(r, 1e-3),) * 3
                tip.visible = ok

    def _draw_rays(self, snap) -> None:
        sc = self.server.scene
        rig = snap.rig
        target = np.asarray(snap.latest.est.p_C, float) if snap.latest is not None else None
        for i, cv in snap.cameras.items():
            if i >= len(rig.cameras):
                continue
            cam = rig.cameras[i]
            uv = np.asarray(cv.uv_px, float).reshape(-1, 2)
            if not len(uv):
                if i in self._rays:
                    self._rays[i].visible = False
                continue
            o, d = rays_C(cam, uv)
            length = (np.linalg.norm(target - o) + RAY_MARGIN_M) if target is not None else 1.5
            seg = np.stack([np.broadcast_to(o, d.shape), o + d * length], axis=1).astype(np.float32)
            self._rays[i] = sc.add_line_segments(f"/C/rays/cam{i}", seg, (60, 160, 60) if i == 0 else (160, 60, 160),
                                                 thickness=0.001)

    def _status_line(self, snap) -> None:
        pub = snap.latest
        parts = [f"**{snap.track_status}**", snap.filter, snap.mode or "stopped"]
        if snap.scenario:
            parts.append(f"scenario {snap.scenario}")
        if pub is not None:
            e = pub.est
            p_mm = np.asarray(e.p_C) * 1e3
            sig = float(np.max(e.sigma_p_m)) * 1e3
            parts.append(f"p = ({p_mm[0]:.1f}, {p_mm[1]:.1f}, {p_mm[2]:.1f}) mm, sigma {sig:.2f} mm")
            nis = e.nis
            if np.isfinite(nis):
                parts.append(f"NIS {nis:.1f}" + (f" / {snap.nis_bound:.1f}" if snap.nis_bound else ""))
        if snap.lag_ms is not None:
            parts.append(f"lag {snap.lag_ms:.2f} ms")
        if pub is not None and len(pub.est.bodies) > 1:  # a line per body: name, state
            parts.append("bodies: " + ", ".join(f"{b.name} {b.state}" for b in pub.est.bodies))
        text = " · ".join(parts)
        if self.gui_status.content != text:
            self.gui_status.content = text

    def _plots(self, snap) -> None:
        h = self.runtime.history.last(PLOT_S, fields=("t_s", "p_C", "a_b_B_m_s2", "w_b_B_rad_s", "nis"))
        t = h["t_s"]
        if len(t) < 2:
            return
        k = max(1, len(t) // PLOT_POINTS)
        t = t[::k] - t[-1]
        p = h["p_C"][::k] * 1e3
        p = p - p.mean(axis=0)  # the motion, not the offset (z ~ 1 m would flatten x, y)
        ba = h["a_b_B_m_s2"][::k] * 1e3
        bw = h["w_b_B_rad_s"][::k] * 1e3
        nis = h["nis"][::k]
        self.gui_pos.data = (t, p[:, 0], p[:, 1], p[:, 2])
        self.gui_ba.data = (t, ba[:, 0], ba[:, 1], ba[:, 2])
        self.gui_bw.data = (t, bw[:, 0], bw[:, 1], bw[:, 2])
        bound = np.full_like(t, snap.nis_bound if snap.nis_bound else np.nan)
        self.gui_nis.data = (t, np.where(np.isfinite(nis), nis, np.nan), bound)
        r = snap.rates_hz
        self._rates.append((float(h["t_s"][-1]), r.get("imu", 0.0), r.get("camera", 0.0),
                            self.runtime.estimate_rate_hz()))
        if self._rates[0][0] > self._rates[-1][0]:  # a new stream
            self._rates = deque([self._rates[-1]], maxlen=self._rates.maxlen)
        if len(self._rates) >= 2:
            a = np.array(self._rates)
            self.gui_rates.data = (a[:, 0] - a[-1, 0], a[:, 1], a[:, 2], a[:, 3])

