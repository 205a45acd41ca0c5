"""Figures of worlds and episodes: summary.png, modes.png, episode.gif, and world maps."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402


def _draw_map(ax, walls, bounds, lm_xy, lm_ids, obstacles=(), label_unique=True):
    for w in walls:
        ax.plot([w[0], w[2]], [w[1], w[3]], color="0.15", lw=1.2, solid_capstyle="butt")
    for p in obstacles:
        ax.fill(p[:, 0], p[:, 1], color="0.3")
    if len(lm_ids):
        ids, inv, counts = np.unique(lm_ids, return_inverse=True, return_counts=True)
        mult = counts[inv]
        sc = ax.scatter(lm_xy[:, 0], lm_xy[:, 1], c=np.minimum(mult, 10), cmap="viridis_r", vmin=1, vmax=10,
                        marker="D", s=14, zorder=3, edgecolors="none")
        if label_unique:
            for k in np.flatnonzero(mult == 1):
                ax.annotate(str(lm_ids[k]), lm_xy[k], fontsize=6, color="crimson", xytext=(2, 2),
                            textcoords="offset points")
    else:
        sc = None
    ax.set_xlim(bounds[0] - 0.05, bounds[2] + 0.05)
    ax.set_ylim(bounds[1] - 0.05, bounds[3] + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return sc


def _ellipse(ax, mean, cov, color, alpha=0.35, nsig=2.0):
    vals, vecs = np.linalg.eigh(cov[:2, :2])
    vals = np.maximum(vals, 1e-12)
    ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    e = Ellipse(mean[:2], 2 * nsig * np.sqrt(vals[1]), 2 * nsig * np.sqrt(vals[0]), angle=ang,
                facecolor=color, edgecolor=color, alpha=alpha, lw=0.8)
    ax.add_patch(e)


def _pose_arrow(ax, pose, color, length=0.12, **kw):
    ax.arrow(pose[0], pose[1], length * np.cos(pose[2]), length * np.sin(pose[2]), color=color,
             width=0.008, head_width=0.04, length_includes_head=True, zorder=5, **kw)


def draw_world(world, out: Path, title: str | None = None):
    fig, ax = plt.subplots(figsize=(7, 7 * (world.bounds[3] - world.bounds[1]) / (world.bounds[2] - world.bounds[0]) + 0.6))
    sc = _draw_map(ax, world.walls, world.bounds, world.landmark_xy, world.landmark_ids, world.obstacles)
    if sc is not None:
        cb = fig.colorbar(sc, ax=ax, shrink=0.7)
        cb.set_label("how many landmarks share the id")
    if world.start_pose is not None:
        _pose_arrow(ax, world.start_pose, "tab:blue")
    ax.set_title(title or f"{world.name}: {len(world.landmark_ids)} landmarks, {len(np.unique(world.landmark_ids))} ids, "
                 f"{len(world.unique_ids)} unique (red labels)")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def _modes_at(arrays, k):
    off = arrays["mode_offsets"]
    s = slice(off[k], off[k + 1])
    return arrays["means"][s], arrays["covs"][s], np.exp(arrays["log_weights"][s]), arrays["mode_ids"][s]


def summary_figure(arrays, events, summary, out: Path):
    """Map, true path, the belief at each replan (covariance ellipses), candidate trajectories
    with the chosen one marked."""
    b = arrays["bounds"]
    fig, ax = plt.subplots(figsize=(9, 9 * (b[3] - b[1]) / (b[2] - b[0]) + 0.8))
    _draw_map(ax, arrays["walls"], b, arrays["landmark_xy"], arrays["landmark_ids"])
    replans = [e for e in events if e["type"] == "replan"]
    cmap = plt.get_cmap("plasma")
    for r_i, e in enumerate(replans):
        col = cmap(r_i / max(1, len(replans)))
        for m, P, w in zip(np.array(e["means"]), np.array(e["covs"]), np.array(e["weights"])):
            _ellipse(ax, m, P, col, alpha=0.25 + 0.5 * w)
            _pose_arrow(ax, m, col, length=0.08)
        for k, c in enumerate(e["candidates"]):
            p = np.array(c["path"])
            chosen = k == e["chosen"]
            ax.plot(p[:, 0], p[:, 1], color="tab:green" if not chosen else col, lw=2.2 if chosen else 0.7,
                    ls="-" if chosen else "--", alpha=0.9 if chosen else 0.5, zorder=4 if chosen else 2)
            if chosen:
                ax.plot(*c["target"][:2], marker="*", ms=13, color=col, mec="k", zorder=6)
    tp = arrays["true_pose"]
    ax.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=1.8, label="true path", zorder=5)
    _pose_arrow(ax, tp[0], "tab:blue")
    ax.plot(*tp[-1, :2], "o", color="tab:blue", ms=6)
    if len(arrays["mode_offsets"]) > 1:
        means, covs, w, _ = _modes_at(arrays, len(arrays["mode_offsets"]) - 2)
        k = int(np.argmax(w))
        _ellipse(ax, means[k], covs[k], "k", alpha=0.6)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="tab:blue", lw=1.8, label="true path"),
               Line2D([], [], color="tab:green", ls="--", lw=0.8, label="candidate trajectories"),
               Line2D([], [], color=cmap(0.3), lw=2.2, label="chosen (colour = replan, early to late)"),
               Line2D([], [], marker="*", color=cmap(0.3), ls="", mec="k", ms=10, label="chosen target"),
               Line2D([], [], marker="o", color=cmap(0.3), alpha=0.5, ls="", ms=9, label="modes at replans (2 sigma)")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, fontsize=7)
    s = summary
    ttl = (f"{s['world']} seed {s['seed']}: {s['initial_modes']} modes -> "
           + (f"localized {'correctly' if s['correct'] else 'WRONGLY'} at t = {s['time_to_localize_s']:.1f} s"
              if s["localized"] else "not localized")
           + f", {s['replans']} replans, {s['collisions']} collisions")
    ax.set_title(ttl, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def modes_figure(arrays, out: Path):
    off = arrays["mode_offsets"]
    t = arrays["t"]
    n = arrays["mode_count"] if "mode_count" in arrays else np.diff(off)
    lw = arrays["log_weights"]
    wmax = np.array([np.exp(lw[off[k]:off[k + 1]].max()) if off[k + 1] > off[k] else np.nan for k in range(len(t))])
    fig, ax1 = plt.subplots(figsize=(7, 3.2))
    ax1.step(t, n, where="post", color="tab:purple", label="number of modes")
    ax1.set_xlabel("simulated time [s]")
    ax1.set_ylabel("number of modes", color="tab:purple")
    ax1.set_ylim(0, max(n.max() if len(n) else 1, 1) + 1)
    ax2 = ax1.twinx()
    ax2.plot(t, wmax, color="tab:orange", label="largest weight")
    ax2.axhline(0.99, color="tab:orange", ls=":", lw=0.8)
    ax2.set_ylabel("largest weight", color="tab:orange")
    ax2.set_ylim(0, 1.05)
    ax1.set_title("modes and the largest weight (dotted: 0.99, localized)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def episode_animation(arrays, events, out: Path, max_frames: int = 120, fps: int = 8):
    """An animated GIF: the true robot, its field of view and the modes over time."""
    b = arrays["bounds"]
    t = arrays["t"]
    frames = np.unique(np.linspace(0, len(t) - 1, min(max_frames, len(t))).astype(int))
    fig, ax = plt.subplots(figsize=(6, 6 * (b[3] - b[1]) / (b[2] - b[0]) + 0.5))
    dets = arrays["det_offsets"]

    def draw(k):
        ax.clear()
        _draw_map(ax, arrays["walls"], b, arrays["landmark_xy"], arrays["landmark_ids"], label_unique=False)
        tp = arrays["true_pose"]
        ax.plot(tp[:k + 1, 0], tp[:k + 1, 1], color="tab:blue", lw=1.2)
        means, covs, w, _ = _modes_at(arrays, k)
        for m, P, wi in zip(means, covs, w):
            _ellipse(ax, m, P, "tab:red", alpha=0.2 + 0.6 * wi)
            _pose_arrow(ax, m, "tab:red", length=0.08)
        _pose_arrow(ax, tp[k], "tab:blue")
        for z in arrays["det_z"][dets[k]:dets[k + 1]]:
            a = tp[k, 2] + z[1]
            ax.plot([tp[k, 0], tp[k, 0] + z[0] * np.cos(a)], [tp[k, 1], tp[k, 1] + z[0] * np.sin(a)],
                    color="gold", lw=0.8)
        n = int(arrays["mode_count"][k]) if "mode_count" in arrays else len(means)
        ax.set_title(f"t = {t[k]:.1f} s, {n} modes" + (f", largest weight {w.max():.2f}" if len(w) else ""),
                     fontsize=9)

    anim = FuncAnimation(fig, draw, frames=frames, interval=1000 // fps)
    anim.save(out, writer=PillowWriter(fps=fps))
    plt.close(fig)


def write_run_figures(run_dir: Path, animation: bool = True) -> list[str]:
    """summary.png, modes.png and (with ``animation``) episode.gif from a run directory, each on
    its own: returns one line per figure that could not be drawn; the run's files are untouched."""
    from ..sim.log import load_log
    import json

    run_dir = Path(run_dir)
    arrays, events = load_log(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    figures = {"summary.png": lambda p: summary_figure(arrays, events, summary, p),
               "modes.png": lambda p: modes_figure(arrays, p)}
    if animation:
        figures["episode.gif"] = lambda p: episode_animation(arrays, events, p)
    from .replay import write_replay

    figures["replay.html"] = lambda p: write_replay(run_dir, p)
    errors = []
    for name, draw in figures.items():
        try:
            draw(run_dir / name)
        except Exception as e:  # a figure never costs the episode's files
            errors.append(f"{name} not written: {type(e).__name__}: {e}")
    return errors
