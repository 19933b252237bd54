"""``dectrig report``: PNG figures of a recording after the paper's Fig. 1-3.

Fig. 1/2 of the paper show V(x(t)) and dV/dt for the batch reactor and the
nonlinear example, with the inter-transmission times per sensor; Fig. 3 the
cumulative distribution D(T, T_sim) of the inter-transmission times, and with
updates the parameters w_i and T_i. Everything is read back from the
recording (``viz.inspect``); matplotlib is the optional ``report`` extra.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from viz import cdf, schema
from viz.inspect import Recording, RecordingError, load_recording, summary_from_recording

DPI = 120


def _rgb(i: int) -> tuple[float, float, float]:
    r, g, b = schema.color(i)
    return (r / 255, g / 255, b / 255)


def _series(rec: Recording, entity: str) -> tuple[np.ndarray, np.ndarray]:
    c = rec.column(entity)
    if c is None or c.t_ns.size == 0:
        return np.zeros(0), np.zeros((0, 1))
    return c.t_ns * 1e-9, c.scalars()


def write_report(recording: Path | str, out: Path | str) -> list[Path]:
    """Write the figures into ``out`` (created); return their paths."""
    try:
        import matplotlib

        matplotlib.use("Agg")  # files only: no display on a test machine
        import matplotlib.pyplot as plt
    except ImportError:
        raise RecordingError(
            "dectrig report needs matplotlib: pip install 'dectrig-net[report]' "
            "(or .venv/bin/pip install matplotlib)"
        ) from None
    rec = load_recording(recording)
    summary = summary_from_recording(rec)
    meta = rec.meta()
    n = int(meta["n"])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"{meta['scenario']} ({meta['trigger']}, seed {meta['seed']})"
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        p = out / name
        fig.savefig(p, dpi=DPI)
        plt.close(fig)
        paths.append(p)

    # Fig. 1-2 (a), (b): V and its derivative along the trajectory.
    fig, (ax_v, ax_dv) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    t, v = _series(rec, schema.V)
    ax_v.plot(t, v[:, 0], color="k", lw=1)
    ax_v.set_ylabel("V(x(t))")
    ax_v.set_yscale("log" if v.size and np.all(v[:, 0] > 0) else "linear")
    t, dv = _series(rec, schema.DV)
    ax_dv.plot(t, dv[:, 0], color="firebrick", lw=1)
    ax_dv.axhline(0.0, color="0.6", lw=0.5)
    ax_dv.set_ylabel("dV/dt")
    ax_dv.set_xlabel("t [s]")
    fig.suptitle(f"{title}: (a) V, (b) dV/dt")
    fig.tight_layout()
    save(fig, "fig_V_dV.png")

    # (c): inter-transmission times t_{j+1} - t_j of each sensor against t_{j+1}.
    fig, ax = plt.subplots(figsize=(7, 4))
    for e in summary["sensors"]:
        ts = np.asarray(e["times"])
        if ts.size >= 2:
            ax.plot(ts[1:], 1e3 * np.diff(ts), ".", ms=3, color=_rgb(e["index"]),
                    label=f"sensor {e['index']}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("inter-transmission time [ms]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{title}: (c) inter-transmission times")
    fig.tight_layout()
    save(fig, "fig_intervals.png")

    # (d): D(T, T_sim), the empirical distribution of the intervals.
    fig, ax = plt.subplots(figsize=(7, 4))
    t_end = float(summary["stopped"]["time"]) if summary.get("stopped") else None
    for e in summary["sensors"]:
        iv = np.sort(cdf.intervals(e["times"], t_end))
        if iv.size:
            ax.step(1e3 * np.concatenate([[0.0], iv]),
                    np.arange(iv.size + 1) / iv.size, where="post",
                    color=_rgb(e["index"]), label=f"sensor {e['index']}")
    ax.set_xlabel("T [ms]")
    ax.set_ylabel("D(T, T_sim)")
    ax.set_ylim(0, 1.02)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"{title}: (d) distribution of inter-transmission times")
    fig.tight_layout()
    save(fig, "fig_cdf.png")

    # Parameters w_i, T_i (step-shaped; constant without updates).
    fig, (ax_w, ax_t) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for entity, ax, scale, label in ((schema.PARAMS_W, ax_w, 1.0, "w_i"),
                                     (schema.PARAMS_T, ax_t, 1e3, "T_i [ms]")):
        t, vals = _series(rec, entity)
        for i in range(min(n, vals.shape[1] if vals.ndim == 2 else 0)):
            ax.step(t, scale * vals[:, i], where="post", color=_rgb(i + 1), label=f"{i + 1}")
        ax.set_ylabel(label)
    ax_w.legend(loc="best", fontsize=8, title="sensor")
    ax_t.set_xlabel("t [s]")
    fig.suptitle(f"{title}: parameters ({summary['controller_updates']} updates)")
    fig.tight_layout()
    save(fig, "fig_params.png")
    return paths
