"""``dectrig sweep --plot DIR``: each metric against each swept key, and the distribution
of the inter-transmission times per grid point (matplotlib: the ``report`` extra).

A metric figure has one line per trigger (and per value of the other swept keys), the
mean over seeds with its 95 % confidence band. The distribution figure adds up the
rows' interval histograms (``interval_hist`` on ``experiments.HIST_EDGES``) over seeds.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dectrig_net.experiments import HIST_EDGES

DPI = 110
MAX_LINES = 12
METRICS = (
    ("tx_total", "transmissions (all sensors)", 1.0),
    ("mean_interval", "mean inter-transmission time [ms]", 1e3),
    ("min_interval", "min inter-transmission time [ms]", 1e3),
    ("V_end", "V(end)", 1.0),
    ("logV_slope", "slope of log V [1/s]", 1.0),
    ("t_below", "time to V < 1e-6 V(0) [s]", 1.0),
    ("converged", "fraction converged", 1.0),
    ("drops_total", "dropped messages", 1.0),
)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _label(agg: dict[str, Any], others: Sequence[str]) -> str:
    parts = [str(agg.get("trigger", agg.get("run.trigger", "")))]
    parts += [f"{k.rsplit('.', 1)[-1]}={agg[k]}" for k in others]
    return ", ".join(p for p in parts if p)


def plot_sweep(
    rows: Sequence[dict[str, Any]],
    aggs: Sequence[dict[str, Any]],
    keys: Sequence[str],
    out: Path | str,
) -> list[Path]:
    """Write the figures into ``out`` (created); return their paths."""
    import matplotlib  # the optional 'report' extra

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    numeric = [
        k
        for k in keys
        if all(isinstance(a[k], int | float) and not isinstance(a[k], bool) for a in aggs)
    ]
    for key in numeric:
        others = [k for k in keys if k != key and k != "run.trigger"]
        groups: dict[str, list[dict[str, Any]]] = {}
        for a in aggs:
            groups.setdefault(_label(a, others), []).append(a)
        for metric, ylabel, scale in METRICS:
            if metric not in aggs[0] or all(a[metric]["mean"] is None for a in aggs):
                continue
            fig, ax = plt.subplots(figsize=(6.4, 4.0))
            for label, members in list(groups.items())[:MAX_LINES]:
                members = sorted(members, key=lambda a: a[key])
                x = np.array([float(a[key]) for a in members])
                m = (
                    np.array(
                        [
                            np.nan if a[metric]["mean"] is None else a[metric]["mean"]
                            for a in members
                        ]
                    )
                    * scale
                )
                ci = (
                    np.array(
                        [0.0 if a[metric]["ci95"] is None else a[metric]["ci95"] for a in members]
                    )
                    * scale
                )
                (line,) = ax.plot(x, m, marker="o", label=label)
                ax.fill_between(x, m - ci, m + ci, color=line.get_color(), alpha=0.2)
            ax.set_xlabel(key)
            ax.set_ylabel(ylabel)
            if metric == "V_end" and all((a[metric]["mean"] or 0) > 0 for a in aggs):
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = out / f"{_safe(metric)}_vs_{_safe(key)}.png"
            fig.savefig(path, dpi=DPI)
            plt.close(fig)
            paths.append(path)
    paths.append(_intervals(rows, aggs, keys, out, plt))
    return paths


def _intervals(
    rows: Sequence[dict[str, Any]],
    aggs: Sequence[dict[str, Any]],
    keys: Sequence[str],
    out: Path,
    plt: Any,
) -> Path:
    counts: dict[int, np.ndarray] = {}
    for r in rows:
        h = np.array([int(c) for c in str(r.get("interval_hist") or "").split()], dtype=float)
        if h.size == HIST_EDGES.size + 1:
            p = int(r["point"])
            counts[p] = counts.get(p, 0) + h
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    centres = np.sqrt(HIST_EDGES[:-1] * HIST_EDGES[1:])
    for a in aggs[:MAX_LINES]:
        h = counts.get(int(a["point"]))
        if h is None or h.sum() == 0:
            continue
        inner = h[1:-1] / h.sum()
        label = ", ".join(f"{k.rsplit('.', 1)[-1]}={a[k]}" for k in keys)
        ax.step(centres * 1e3, inner, where="mid", label=label)
    occupied = [np.flatnonzero(h[1:-1]) for h in counts.values() if h[1:-1].any()]
    if occupied:  # the decades that hold intervals, not the whole 1 us .. 10 s range
        lo = min(int(o[0]) for o in occupied)
        hi = max(int(o[-1]) for o in occupied)
        ax.set_xlim(
            HIST_EDGES[max(lo - 1, 0)] * 1e3, HIST_EDGES[min(hi + 2, HIST_EDGES.size - 1)] * 1e3
        )
    ax.set_xscale("log")
    ax.set_xlabel("inter-transmission time [ms]")
    ax.set_ylabel("fraction of intervals (10 bins per decade)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "intervals.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
