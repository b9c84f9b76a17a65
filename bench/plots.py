"""PNG plots of the accuracy benchmark (matplotlib, Agg backend; no display needed).

- :func:`plot_oscillation`: like the thesis's Figures 5.25-5.27 (50 Hz) and 5.29-5.31
  (12.5 Hz): estimate, truth and optical position per axis over two periods of the 1 cm
  oscillation, plus the attitude error (the thesis's 5.28 shows angles without a reference;
  we have one). Axes are ``C`` in the OpenCV convention (``z`` = depth; the thesis's ``x``).
  The optical tracker is drawn as held between its exposures (what is available at the IMU
  rate), with a dot at each exposure.
- :func:`plot_occlusion`: position error per axis over time with the filter's 3-sigma envelope
  and the PCRB's, occlusion windows shaded.
- :func:`plot_nees`: the pose NEES (6 dof) over time, averaged over 1 s, per case, with the
  95 % chi-square band of a 1-s average of independent samples (a guide: the samples are
  correlated).

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


OSC_FREQ_HZ = float(np.sqrt(10.0 / 0.005) / (2 * np.pi))  # sim.trajectories.fast_oscillation defaults


def _window_mask(t, t0, t1):
    return (t >= t0) & (t <= t1)


def plot_oscillation(res, path: Path, *, filt: str = "riekf", t_start_s: float = 10.0, periods: float = 2.0) -> Path:
    """Two periods of the oscillation from ``t_start_s`` after the start of ``res`` (a
    :class:`bench.accuracy.CaseResult`)."""
    cd = res.data
    t0 = cd.t0_s + t_start_s
    t1 = t0 + periods / OSC_FREQ_HZ
    tr = cd.truth
    mt = _window_mask(tr.t_s, t0 - 0.02, t1 + 0.02)
    ref = tr.p_C[tr.t_s >= cd.t0_s + 5.0].mean(axis=0)
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    rate = res.case.cam_rate_hz or 50.0
    fig.suptitle(f"{res.case.name}: 1 cm oscillation, cameras {rate:g} Hz, IMU 250 Hz "
                 f"(thesis Fig. {'5.25-5.28' if rate >= 50 else '5.29-5.31'})", fontsize=11)
    s = res.series.get(filt)
    o = res.series.get("optical")
    opt_frames = None
    if o is not None:
        # the optical poses at their own exposures (the held series changes value at each one)
        change = np.r_[True, np.any(np.diff(o.p_C, axis=0) != 0, axis=1)]
        opt_frames = (o.t_s[change], o.p_C[change])
    for i, ax in enumerate(axes[:3]):
        ax.plot((tr.t_s[mt] - cd.t0_s), (tr.p_C[mt, i] - ref[i]) * 1e3, "k-", lw=1.5, label="truth")
        if s is not None:
            m = _window_mask(s.t_s, t0 - 0.02, t1 + 0.02)
            ax.plot(s.t_s[m] - cd.t0_s, (s.p_C[m, i] - ref[i]) * 1e3, "-", color="tab:blue", lw=1.2,
                    label=f"{filt} (250 Hz)")
        if o is not None:
            m = _window_mask(o.t_s, t0 - 0.02, t1 + 0.02)
            ax.step(o.t_s[m] - cd.t0_s, (o.p_C[m, i] - ref[i]) * 1e3, where="post", color="tab:orange", lw=1.0,
                    label="optical (held)")
            tf, pf = opt_frames
            mf = _window_mask(tf, t0 - 0.02, t1 + 0.02)
            ax.plot(tf[mf] - cd.t0_s, (pf[mf, i] - ref[i]) * 1e3, "o", color="tab:orange", ms=3)
        ax.set_ylabel(f"{'xyz'[i]}_C - mean (mm)" + ("  [depth]" if i == 2 else ""))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    ax = axes[3]
    for name, ser, style in ((filt, s, "-"), ("optical (held)", o, "-")):
        if ser is None:
            continue
        m = _window_mask(ser.t_s, t0 - 0.02, t1 + 0.02)
        ax.plot(ser.t_s[m] - cd.t0_s, np.degrees(np.linalg.norm(ser.e_th[m], axis=1)), style, lw=1.0,
                label=name, color="tab:blue" if ser is s else "tab:orange")
    ax.set_ylabel("attitude error (deg)")
    ax.set_xlabel("time since start (s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(t0 - cd.t0_s, t1 - cd.t0_s)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def plot_occlusion(res, path: Path, *, filt: str = "riekf", t_start_s: float = 5.0) -> Path:
    """Position error per axis with the filter's 3-sigma and the PCRB's 3-sigma; occlusions shaded."""
    cd = res.data
    s = res.series[filt]
    b = res.bound
    m = s.t_s >= cd.t0_s + t_start_s
    mb = b.t_s >= cd.t0_s + t_start_s
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    fig.suptitle(f"{res.case.name}: {res.case.description}\n{filt} position error, its 3-sigma, PCRB 3-sigma",
                 fontsize=10)
    t = s.t_s[m] - cd.t0_s
    tb = b.t_s[mb] - cd.t0_s
    for i, ax in enumerate(axes[:3]):
        sd = np.sqrt(np.clip(s.P_pose[m, i, i], 0, None))
        sb = np.sqrt(np.clip(b.P_pose[mb, i, i], 0, None))
        ax.fill_between(t, -3e3 * sd, 3e3 * sd, color="tab:blue", alpha=0.2, lw=0, label=f"{filt} 3-sigma")
        ax.plot(tb, 3e3 * sb, "k--", lw=0.8, label="PCRB 3-sigma")
        ax.plot(tb, -3e3 * sb, "k--", lw=0.8)
        ax.plot(t, s.e_p[m, i] * 1e3, color="tab:blue", lw=0.8, label="error")
        ax.set_ylabel(f"e_{'xyz'[i]} (mm)")
        ax.grid(alpha=0.3)
    ax = axes[3]
    ax.plot(t, np.linalg.norm(s.e_p[m], axis=1) * 1e3, color="tab:blue", lw=0.8, label=f"|e_p| {filt}")
    o = res.series.get("optical")
    if o is not None:
        mo = o.t_s >= cd.t0_s + t_start_s
        ax.plot(o.t_s[mo] - cd.t0_s, np.linalg.norm(o.e_p[mo], axis=1) * 1e3, color="tab:orange", lw=0.6,
                alpha=0.8, label="|e_p| optical (held)")
    ax.plot(tb, np.sqrt(np.trace(b.P_pose[mb, :3, :3], axis1=1, axis2=2)) * 1e3, "k--", lw=0.8,
            label="PCRB sqrt(trace)")
    ax.set_ylabel("|e_p| (mm)")
    ax.set_xlabel("time since start (s)")
    top = np.percentile(np.linalg.norm(s.e_p[m], axis=1) * 1e3, 99.9) * 1.5 if m.any() else 1.0
    ax.set_ylim(0, max(top, 1.0))
    ax.grid(alpha=0.3)
    for a in axes:
        for o0, o1 in cd.occlusions_s:
            a.axvspan(o0 - cd.t0_s, o1 - cd.t0_s, color="tab:red", alpha=0.15, lw=0)
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def plot_nees(results, path: Path, *, filt: str = "riekf", avg_s: float = 1.0) -> Path:
    """Pose NEES (6 dof) over time, moving average over ``avg_s``, one panel per case."""
    from scipy.stats import chi2

    rows = [r for r in results if filt in r.series]
    n = max(1, len(rows))
    cols = 2 if n > 1 else 1
    nr = (n + cols - 1) // cols
    fig, axes = plt.subplots(nr, cols, figsize=(10, 2.2 * nr), squeeze=False)
    fig.suptitle(f"{filt}: pose NEES (6 dof), {avg_s:g}-s moving average; dashed: 6 and the 95 % band of a "
                 f"{avg_s:g}-s mean at 50 Hz", fontsize=10)
    for ax, r in zip(axes.ravel(), rows):
        s = r.series[filt]
        t = s.t_s - r.data.t0_s
        v = s.nees6
        ok = np.isfinite(v)
        if ok.sum() > 2:
            dt = float(np.median(np.diff(t[ok])))
            w = max(1, int(round(avg_s / dt)))
            ma = np.convolve(np.where(ok, v, 0.0), np.ones(w), "same") / np.maximum(
                np.convolve(ok.astype(float), np.ones(w), "same"), 1.0)
            ax.plot(t, ma, lw=0.8)
        k = int(50 * avg_s)  # independent updates in a window, roughly
        lo, hi = chi2.ppf(0.025, 6 * k) / k, chi2.ppf(0.975, 6 * k) / k
        ax.axhline(6.0, color="k", ls="--", lw=0.7)
        ax.axhspan(lo, hi, color="k", alpha=0.08)
        for o0, o1 in r.data.occlusions_s:
            ax.axvspan(o0 - r.data.t0_s, o1 - r.data.t0_s, color="tab:red", alpha=0.15, lw=0)
        ax.set_title(r.case.name, fontsize=9)
        ax.set_ylim(0, 20)
        ax.axvline(5.0, color="tab:green", lw=0.7)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(rows):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return Path(path)


def plot_all(results, out_dir: Path) -> list[Path]:
    """Every plot for the cases present; returns the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for r in results:
        if r.case.scenario == "fast_oscillation" and "riekf" in r.series:
            dur = float(r.data.truth.t_s[-1] - r.data.t0_s)
            start = 10.0 if dur > 12.0 else max(5.0, dur - 1.0)
            files.append(plot_oscillation(r, out_dir / f"oscillation_{r.case.name}.png", t_start_s=start))
        if r.data.occlusions_s and "riekf" in r.series:
            files.append(plot_occlusion(r, out_dir / f"occlusion_{r.case.name}.png"))
    if any("riekf" in r.series for r in results):
        files.append(plot_nees(results, out_dir / "nees_riekf.png"))
    return files


__all__ = ["plot_oscillation", "plot_occlusion", "plot_nees", "plot_all"]
