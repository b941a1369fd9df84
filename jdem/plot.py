"""Matplotlib pictures of a run file: side/plan snapshots, capture profiles, animation."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection, PolyCollection  # noqa: E402

from jdem import outputs  # noqa: E402
from jdem.export import log_axes, log_half_lengths  # noqa: E402
from jdem.io import read_frames  # noqa: E402
from jdem.system import GRAVEL, WATER  # noqa: E402

COLOURS = {GRAVEL: "#8c6d46", WATER: "#3a7bd5"}
PILLAR_COLOUR = "#444444"
WOOD_COLOUR, WOOD_EDGE = "#e3b565", "#5b3a14"
"""Logs: light wood, dark outline (they lie on the brown gravel)."""

CAP_POINTS = 16
"""Points on each half end face of a log's outline."""


def _save(fig, path):
    """Write a figure through :func:`jdem.outputs.replace_atomically` and close it."""
    try:
        return outputs.replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    finally:
        plt.close(fig)


def _discs(ax, centres, radius, colour, alpha):
    d = 2 * radius
    ax.add_collection(
        EllipseCollection(
            d,
            d,
            np.zeros_like(d),
            units="xy",
            offsets=centres,
            offset_transform=ax.transData,
            facecolors=colour,
            edgecolors="none",
            alpha=alpha,
        )
    )


def log_outlines(centres, axes, half_length, radius, view: str, points: int = CAP_POINTS):
    """Outlines (n_logs, 2 x points, 2) [m] of cylinders projected onto a view's plane.

    A cylinder's shadow is its axis segment widened by its end face's shadow, an ellipse of
    semi-axes R (across the projected axis) and R |a_h| (along it, a_h the axis component
    along the hidden direction): two straight sides and the outer halves of the end
    ellipses, sampled at ``points`` each. A log seen end-on is a disc of radius R.

    Args:
      centres, axes: the logs' centres [m] and unit axes (n_logs, 3), flume frame.
      half_length, radius: L/2 and D/2 (n_logs,) [m].
      view: "side" (x-z) or "plan" (x-y).
    """
    shown, hidden = ((0, 2), 1) if view == "side" else ((0, 1), 2)
    along = axes[:, shown]
    size = np.linalg.norm(along, axis=1, keepdims=True)
    unit = np.where(size > 1e-12, along / np.maximum(size, 1e-12), [1.0, 0.0])
    across = np.stack([-unit[:, 1], unit[:, 0]], 1)
    r, flat = radius[:, None, None], np.abs(axes[:, hidden])[:, None, None]
    phi = np.linspace(-0.5 * np.pi, 0.5 * np.pi, points)[None, :, None]
    tip = (half_length[:, None] * along)[:, None]
    centre = centres[:, None, list(shown)]

    def cap(sign):  # the outer half of one end's ellipse, walked counter-clockwise
        return centre + sign * (
            tip + r * (flat * np.cos(phi) * unit[:, None] + np.sin(phi) * across[:, None])
        )

    return np.concatenate([cap(1.0), cap(-1.0)], 1)


def _logs(ax, run: dict, frame: int, view: str):
    """Draw the logs of one frame as cylinders, on top of the particles."""
    logs = run["logs"]
    outline = log_outlines(
        run["log_position"][frame],
        log_axes(run["log_orientation"][frame]),
        log_half_lengths(logs["offsets"], logs["radius"]),
        logs["radius"],
        view,
    )
    ax.add_collection(
        PolyCollection(
            outline, facecolors=WOOD_COLOUR, edgecolors=WOOD_EDGE, linewidths=0.6, zorder=2.5
        )
    )


def draw_view(ax, run: dict, frame: int, view: str):
    """Draw one frame in "side" (x-z) or "plan" (x-y) view, water over gravel, logs over
    both."""
    axes = (0, 2) if view == "side" else (0, 1)
    x = run["position"][frame]
    kind, radius = run["kind"], run["radius"]
    # paint far-to-near along the hidden axis so nearer spheres are on top
    hidden = 1 if view == "side" else 2
    for k, alpha in ((GRAVEL, 1.0), (WATER, 0.55)):
        sel = np.nonzero(kind == k)[0]
        sel = sel[np.argsort(-x[sel, hidden] if view == "side" else x[sel, hidden])]
        _discs(ax, x[sel][:, axes], radius[sel], COLOURS[k], alpha)
    if "logs" in run:
        _logs(ax, run, frame, view)
    pil = run["pillars"]
    for i in range(len(pil.get("x", []))):
        if view == "side":
            ax.add_patch(
                plt.Rectangle(
                    (pil["x"][i] - pil["radius"][i], pil["z0"][i]),
                    2 * pil["radius"][i],
                    pil["z1"][i] - pil["z0"][i],
                    color=PILLAR_COLOUR,
                    alpha=0.35,
                )
            )
        else:
            ax.add_patch(
                plt.Circle((pil["x"][i], pil["y"][i]), pil["radius"][i], color=PILLAR_COLOUR)
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x downstream [m]")
    ax.set_ylabel("z [m]" if view == "side" else "y [m]")


def _limits(run):
    """x, z and y limits: the domain, with every particle and log in view."""
    x = run["position"][..., 0]
    r = run["radius"].max(initial=0.0)
    attrs = run["attrs"]
    import tomllib

    dom = tomllib.loads(attrs["scene_text"]).get("domain", {})
    xlo, xhi = x.min(initial=np.inf) - r, x.max(initial=-np.inf) + r
    z = run["position"][..., 2]
    zmax = np.percentile(z, 99.5) + 3 * r if z.size else 0.0
    if "logs" in run:  # every log in view
        half = log_half_lengths(run["logs"]["offsets"], run["logs"]["radius"])
        xlog = run["log_position"][..., 0]
        xlo, xhi = min(xlo, float((xlog - half).min())), max(xhi, float((xlog + half).max()))
        zmax = max(zmax, float((run["log_position"][..., 2] + half).max()))
    xlim = (min(0.0, xlo), max(dom.get("length", xhi), xhi))
    ylim = (0.0, dom["width"] if "width" in dom else run["position"][..., 1].max() + r)
    return xlim, (0.0, zmax), ylim


def frames_at(run: dict, times) -> list[int]:
    """Indices of the recorded frames nearest to ``times`` [s]."""
    t = run["time"]
    return [int(np.argmin(np.abs(t - ti))) for ti in times]


def snapshots(run: dict, times, path, title=""):
    """Side and plan views at ``times``, labelled (a), (b), ... like the paper's Fig. 3."""
    idx = frames_at(run, times)
    xlim, zlim, ylim = _limits(run)
    fig, axes = plt.subplots(len(idx), 2, figsize=(12, 2.0 * len(idx) + 0.6), squeeze=False)
    for row, i in enumerate(idx):
        for col, view in enumerate(("side", "plan")):
            ax = axes[row, col]
            draw_view(ax, run, i, view)
            ax.set_xlim(*xlim)
            ax.set_ylim(*(zlim if view == "side" else ylim))
            ax.set_title(f"({chr(97 + row)}) t = {run['time'][i]:.3f} s, {view} view", fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def profiles_figure(run: dict, path):
    """Captured fractions (gravel, and logs where the run has them), outflow, pillar force
    and deposit height curves."""
    prof = run.get("profiles")
    if not prof:
        return None
    t = prof["time"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    ax = axes[0, 0]
    if "captured_fraction" in prof:
        ax.plot(t, prof["captured_fraction"], color=COLOURS[GRAVEL], label="gravel")
    if "captured_log_fraction" in prof:
        ax.plot(t, prof["captured_log_fraction"], color=WOOD_EDGE, label="logs")
        ax.legend()
    ax.set(
        xlabel="t [s]",
        ylabel="captured volume fraction [-]",
        ylim=(-0.02, 1.02),
        title="volume upstream of the dam line",
    )
    ax = axes[0, 1]
    if "outflow_volume" in prof:
        ax.plot(t, prof["outflow_volume"] * 1e6, color=COLOURS[WATER])
    ax.set(
        xlabel="t [s]",
        ylabel="water outflow volume [cm^3]",
        title="water volume downstream of the dam line",
    )
    ax = axes[1, 0]
    if "pillar_force" in prof:
        f = prof["pillar_force"]
        ax.plot(t, f[:, 0], label="F_x (downstream)")
        ax.plot(t, np.linalg.norm(f, axis=1), label="|F|", alpha=0.6)
        ax.legend()
    ax.set(xlabel="t [s]", ylabel="force on pillars [N]", title="total force on the dam")
    ax = axes[1, 1]
    if "deposit_height" in prof:
        for ti, h in zip(prof["deposit_time"], prof["deposit_height"], strict=True):
            ax.step(prof["deposit_x"], h * 1e3, where="mid", label=f"t = {ti:.2f} s")
        if "dam_x" in prof:
            ax.axvline(float(prof["dam_x"]), color=PILLAR_COLOUR, ls="--", lw=1)
        ax.legend(fontsize=7)
    ax.set(xlabel="x [m]", ylabel="gravel surface height [mm]", title="deposit shape")
    fig.tight_layout()
    return _save(fig, path)


def animate(run: dict, path, view="side", fps=15):
    """GIF (or MP4 when the name ends in .mp4 and ffmpeg exists) of one view over all frames."""
    from matplotlib import animation

    xlim, zlim, ylim = _limits(run)
    fig, ax = plt.subplots(figsize=(10, 3.2))

    def draw(i):
        ax.clear()
        draw_view(ax, run, i, view)
        ax.set_xlim(*xlim)
        ax.set_ylim(*(zlim if view == "side" else ylim))
        ax.set_title(f"t = {run['time'][i]:.3f} s")

    anim = animation.FuncAnimation(fig, draw, frames=len(run["time"]))
    path = Path(path)
    if path.suffix == ".mp4" and animation.writers.is_available("ffmpeg"):
        writer = animation.FFMpegWriter(fps=fps)
    else:
        path, writer = path.with_suffix(".gif"), animation.PillowWriter(fps=fps)
    try:
        return outputs.replace_atomically(path, lambda tmp: anim.save(tmp, writer=writer))
    finally:
        plt.close(fig)


PICTURES = ("snapshots.png", "profiles.png")
ANIMATION = "animation.gif"


def plot_run(path, out_dir=None, times=None, animation=False, force=False):
    """Every picture of a run file into ``out_dir`` (default: beside the run file, named as
    it); returns the written paths. Pictures that exist are replaced only with ``force``
    (else :class:`jdem.outputs.OutputError`, before anything is drawn)."""
    out_dir = Path(out_dir or Path(path).with_suffix(""))
    for name in PICTURES + ((ANIMATION,) if animation else ()):
        outputs.check_output(out_dir / name, force=force, continue_with=None)
    run = read_frames(path)
    run.setdefault("position", np.zeros((len(run["time"]), 0, 3)))  # a scene of logs alone
    out_dir.mkdir(parents=True, exist_ok=True)
    if times is None:
        times = np.linspace(run["time"][0], run["time"][-1], 6)
    title = f"{run['attrs'].get('scene_name', '')}"
    written = [snapshots(run, times, out_dir / PICTURES[0], title)]
    prof = profiles_figure(run, out_dir / PICTURES[1])
    if prof:
        written.append(prof)
    if animation:
        written.append(animate(run, out_dir / ANIMATION))
    return written
