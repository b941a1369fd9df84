"""The picture of a fit: measured against simulated profiles with the ensemble band, and the
history of the loss and of each coefficient against the cost spent."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def fit_figure(profiles: dict, history: dict, names, path, truth=None):
    """Write ``path`` (PNG): one panel per fitted series, then the loss and coefficient paths."""
    n = len(profiles) + 1 + len(names)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    axes = axes.ravel()
    for ax, (key, p) in zip(axes, profiles.items(), strict=False):
        x = np.asarray(p["coordinate"])
        ax.errorbar(x, p["measured"], p["sigma"], fmt="k.", ms=3, lw=0.8, label="measured")
        ax.fill_between(x, p["band_low"], p["band_high"], color="C0", alpha=0.25, lw=0)
        ax.plot(x, p["fitted"], "C0-", label="fitted (mean, packing band)")
        ax.plot(x, p["start"], "C1--", lw=1, label="start")
        ax.set_title(key, fontsize=9)
        ax.tick_params(labelsize=8)
    axes[0].legend(fontsize=7)
    cost = np.asarray(history.get("cost", []))
    ax = axes[len(profiles)]
    if len(cost):
        ax.semilogy(cost, np.maximum(np.asarray(history["loss"]), 1e-12), "k.-")
    ax.set_xlabel("forward-run equivalents", fontsize=8)
    ax.set_title("loss", fontsize=9)
    for i, name in enumerate(names):
        ax = axes[len(profiles) + 1 + i]
        if len(cost):
            ax.semilogy(cost, np.asarray(history["values"])[:, i], "C0.-")
        if truth and name in truth:
            ax.axhline(truth[name], color="k", ls=":", label="truth")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("forward-run equivalents", fontsize=8)
    for ax in axes[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
