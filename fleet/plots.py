"""Plots of a batch (matplotlib, Agg backend): written next to the summary.

- ``rmse.png``: position and attitude RMSE per recording and filter (recordings with truth);
- ``errors-<n>.png``: position and attitude error over device time, one figure per recording
  with truth, one line per filter;
- ``nis.png``: ``sum NIS / sum dof`` per pair with the consistent value 1.

Lazy imports (deliberate): Dask, matplotlib, tqdm, scipy and the replay pipeline are imported where
used (the [fleet] extra is optional; start time of a worker).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(rec: str) -> str:
    return Path(rec).stem


def write_plots(out: Path, rows: list[dict[str, Any]], series: dict[tuple[str, str], dict]) -> list[Path]:
    plt = _plt()
    files: list[Path] = []
    ok = [r for r in rows if r.get("ok")]
    recs = list(dict.fromkeys(r["recording"] for r in rows))
    filters = list(dict.fromkeys(r["filter"] for r in rows))
    scored = [r for r in ok if r.get("pos_rmse_mm") is not None]
    if scored:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        with_truth = [rec for rec in recs if any(r["recording"] == rec for r in scored)]
        x = np.arange(len(with_truth))
        w = 0.8 / max(1, len(filters))
        for k, f in enumerate(filters):
            for ax, key, unit in ((axes[0], "pos_rmse_mm", "position RMSE (mm)"),
                                  (axes[1], "att_rmse_deg", "attitude RMSE (deg)")):
                vals = [next((r[key] for r in scored if r["recording"] == rec and r["filter"] == f), np.nan)
                        for rec in with_truth]
                ax.bar(x + (k - (len(filters) - 1) / 2) * w, vals, w, label=f)
                ax.set_ylabel(unit)
        for ax in axes:
            ax.set_xticks(x, [_label(r) for r in with_truth], rotation=20, ha="right")
            ax.grid(axis="y", alpha=0.3)
        axes[0].legend()
        fig.suptitle("error against truth (after the first 5 s)")
        fig.tight_layout()
        files.append(_save(fig, out / "rmse.png", plt))
    for n, rec in enumerate(recs, start=1):
        mine = {f: series[(rec, f)] for f in filters if (rec, f) in series}
        if not mine:
            continue
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        for f, s in mine.items():
            axes[0].plot(s["t_s"], s["pos_err_mm"], lw=0.8, label=f)
            axes[1].plot(s["t_s"], s["att_err_deg"], lw=0.8, label=f)
        axes[0].set_ylabel("|position error| (mm)")
        axes[1].set_ylabel("|attitude error| (deg)")
        axes[1].set_xlabel("device time t_s (s)")
        axes[0].legend()
        for ax in axes:
            ax.grid(alpha=0.3)
        fig.suptitle(_label(rec))
        fig.tight_layout()
        files.append(_save(fig, out / f"errors-{n:03d}-{_label(rec)}.png", plt))
    with_nis = [r for r in ok if r.get("nis_per_dof") is not None]
    if with_nis:
        fig, ax = plt.subplots(figsize=(max(5, 0.5 * len(with_nis) + 2), 4))
        ax.bar(range(len(with_nis)), [r["nis_per_dof"] for r in with_nis])
        ax.axhline(1.0, color="k", lw=1, ls="--", label="consistent (1)")
        ax.set_xticks(range(len(with_nis)), [f"{_label(r['recording'])}\n{r['filter']}" for r in with_nis],
                      fontsize=8)
        ax.set_ylabel("sum NIS / sum dof")
        ax.legend()
        fig.tight_layout()
        files.append(_save(fig, out / "nis.png", plt))
    return files


def _save(fig, path: Path, plt) -> Path:
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path
