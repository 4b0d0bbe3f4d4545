"""Figures of a tuning run: loss curves, gains over iterations, before/after trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from twsbr_jax.sim.columns import REF, ST  # noqa: E402


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _arr(history, key):
    return np.array([np.nan if h.get(key) is None else h[key] for h in history], float)


def plot_loss(history, path: Path, title: str = "", held_out: bool = True) -> None:
    plt = _plt()
    it = _arr(history, "iteration")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    a1.semilogy(it, _arr(history, "loss"), "o-", ms=3, label="training objective")
    a1.semilogy(it, _arr(history, "val"), "s--", ms=3,
                label="validation cost (held-out robots)" if held_out else "validation cost (exact streaming loss)")
    a1.set_xlabel("iteration")
    a1.set_ylabel("cost")
    a1.grid(True, which="both", alpha=0.3)
    a1.legend()
    a1.set_title("loss")
    g = _arr(history, "grad_norm")
    if np.any(np.isfinite(g)):
        a2.semilogy(it, g, "o-", ms=3, color="C2")
        a2.set_ylabel("|gradient| of the objective")
    else:
        a2.text(0.5, 0.5, "derivative-free method:\nno gradient", ha="center", va="center", transform=a2.transAxes)
    a2.set_xlabel("iteration")
    a2.grid(True, which="both", alpha=0.3)
    a2.set_title("gradient norm")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_gains(history, path: Path, title: str = "") -> None:
    plt = _plt()
    it = _arr(history, "iteration")
    names = list(history[0]["gains"])
    fig, ax = plt.subplots(figsize=(9, 5))
    for i, n in enumerate(names):
        v = np.array([h["gains"][n] for h in history])
        ax.semilogy(it, v / v[0], "-", lw=1.6, color=plt.cm.tab20(i % 20), label=f"{n} ({v[0]:.3g} -> {v[-1]:.3g})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("gain / start value")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="best")
    ax.set_title(title or "gains over iterations")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_before_after(before, after, path: Path, labels=("start gains", "tuned gains"), title: str = "") -> None:
    """before/after: trajectory dicts from `twsbr_jax.simulate` (t, state, reference,
    position_error)."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 7.5))
    gs = fig.add_gridspec(2, 2)
    axp = fig.add_subplot(gs[:, 0])
    ref = after["reference"]
    axp.plot(ref[:, REF["X"]], ref[:, REF["Y"]], "k-", lw=3, alpha=0.25, label="reference")
    for tr, lab, c in ((before, labels[0], "C3"), (after, labels[1], "C0")):
        axp.plot(tr["state"][:, ST["X"]], tr["state"][:, ST["Y"]], "-", lw=1, color=c, label=lab)
    axp.set_aspect("equal")
    axp.set_xlabel("X [m]")
    axp.set_ylabel("Y [m]")
    axp.legend(loc="upper right", fontsize=9)
    axp.grid(True, alpha=0.3)
    axp.set_title("path")
    axe = fig.add_subplot(gs[0, 1])
    for tr, lab, c in ((before, labels[0], "C3"), (after, labels[1], "C0")):
        e = np.maximum(tr["position_error"], 1e-7) * 1e3
        mx = np.max(tr["position_error"][tr["t"] > 5.0]) * 1e3 if np.any(tr["t"] > 5.0) else np.max(e)
        axe.semilogy(tr["t"], e, "-", lw=1, color=c, label=f"{lab} (max after 5 s: {mx:.2f} mm)")
    axe.axhline(2.0, color="k", ls=":", lw=1, label="paper's claim: 2 mm")
    axe.axvline(5.0, color="gray", ls="--", lw=0.8)
    axe.set_ylabel("position error [mm]")
    axe.legend(fontsize=8, loc="lower right")
    axe.grid(True, which="both", alpha=0.3)
    axt = fig.add_subplot(gs[1, 1], sharex=axe)
    axt.plot(after["t"], after["reference"][:, REF["alpha"]] * 1e3, "k-", lw=3, alpha=0.25, label="lean feed-forward")
    for tr, lab, c in ((before, labels[0], "C3"), (after, labels[1], "C0")):
        axt.plot(tr["t"], tr["state"][:, ST["alpha"]] * 1e3, "-", lw=1, color=c, label=lab)
    axt.set_xlabel("t [s]")
    axt.set_ylabel("tilt alpha [mrad]")
    axt.legend(fontsize=8, loc="upper right")
    axt.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
