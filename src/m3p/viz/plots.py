"""Figures of worlds and episodes: summary.png, modes.png, episode.gif, and world maps."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402


def _draw_map(ax, walls, bounds, lm_xy, lm_ids, obstacles=(), label_unique=True, lm_yaw=None, occupancy=None):
    from matplotlib.collections import LineCollection

    if occupancy is not None:  # the map's occupied cells, as the robot's map shows them
        H, W = occupancy.shape
        o = occupancy.origin
        from matplotlib.transforms import Affine2D

        im = ax.imshow(occupancy.occupied, cmap="Greys", vmin=0, vmax=2.5, origin="lower", interpolation="nearest",
                       extent=(0, W * occupancy.resolution, 0, H * occupancy.resolution), zorder=0)
        im.set_transform(Affine2D().rotate(o[2]).translate(o[0], o[1]) + ax.transData)
    walls = np.asarray(walls, dtype=float).reshape(-1, 4)
    ax.add_collection(LineCollection(walls.reshape(-1, 2, 2), colors="0.15", linewidths=1.2, capstyle="butt"))
    for p in obstacles:
        ax.fill(p[:, 0], p[:, 1], color="0.3")
    if lm_yaw is not None and np.isfinite(lm_yaw).any():  # a tick where each facing marker looks
        f = np.isfinite(lm_yaw)
        tip = lm_xy[f] + 0.1 * np.column_stack([np.cos(lm_yaw[f]), np.sin(lm_yaw[f])])
        ax.add_collection(LineCollection(np.stack([lm_xy[f], tip], axis=1), colors="0.45", linewidths=0.8, zorder=2))
    if len(lm_ids):
        ids, inv, counts = np.unique(lm_ids, return_inverse=True, return_counts=True)
        mult = counts[inv]
        sc = ax.scatter(lm_xy[:, 0], lm_xy[:, 1], c=np.minimum(mult, 10), cmap="viridis_r", vmin=1, vmax=10,
                        marker="D", s=14, zorder=3, edgecolors="none")
        if label_unique:
            import matplotlib.patheffects as pe

            halo = [pe.withStroke(linewidth=2.5, foreground="white")]
            for i, k in enumerate(np.flatnonzero(mult == 1)):
                ax.annotate(str(lm_ids[k]), lm_xy[k], fontsize=8, fontweight="bold", color="crimson",
                            xytext=(4, 4 + 7 * (i % 2)), textcoords="offset points", path_effects=halo, zorder=9)
    else:
        sc = None
    ax.set_xlim(bounds[0] - 0.05, bounds[2] + 0.05)
    ax.set_ylim(bounds[1] - 0.05, bounds[3] + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return sc


def _pose_arrow(ax, pose, color, length=0.12, **kw):
    ax.arrow(pose[0], pose[1], length * np.cos(pose[2]), length * np.sin(pose[2]), color=color,
             width=0.008, head_width=0.04, length_includes_head=True, zorder=5, **kw)


def draw_world(world, out: Path, title: str | None = None):
    fig, ax = plt.subplots(figsize=(7, 7 * (world.bounds[3] - world.bounds[1]) / (world.bounds[2] - world.bounds[0]) + 0.6))
    sc = _draw_map(ax, world.walls, world.bounds, world.landmark_xy, world.landmark_ids, world.obstacles,
                   lm_yaw=world.landmark_yaw, occupancy=world.occupancy)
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


MIN_AXIS = 0.015  # m: a 2-sigma ellipse is drawn at least this wide, or a tracked mode vanishes


def _visible_ellipse(ax, mean, cov, color, alpha, lw=1.0, zorder=4):
    vals, vecs = np.linalg.eigh(cov[:2, :2])
    axes = np.maximum(2.0 * 2.0 * np.sqrt(np.maximum(vals, 1e-12)), 2 * MIN_AXIS)
    ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    ax.add_patch(Ellipse(mean[:2], axes[1], axes[0], angle=ang, facecolor=color, edgecolor=color,
                         alpha=alpha, lw=lw, zorder=zorder))


def _replans(events):
    return [e for e in events if e["type"] == "replan" and e.get("planner") != "errands"]


def _true_weights(arrays):
    """Per step: the largest weight and that of the mode within the correctness bounds of the truth."""
    from ..sim.metrics import near_truth

    tp = arrays["true_pose"]
    wmax, wtrue = np.full(len(tp), np.nan), np.full(len(tp), np.nan)
    for k in range(len(tp)):
        means, _, w, _ = _modes_at(arrays, k)
        if len(w) == 0:
            continue
        wmax[k] = w.max()
        ok = near_truth(means, tp[k])
        wtrue[k] = w[ok].max() if ok.any() else 0.0
    return wmax, wtrue


def summary_figure(arrays, events, summary, out: Path):
    """The map, the true path with its start and end, the final estimate, the belief at each
    replan and every candidate drawn where the robot drives it (the true frame), the chosen
    plans coloured by replan time."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    from .frames import as_driven, true_pose_at

    b = arrays["bounds"]
    fig, ax = plt.subplots(figsize=(10, 8.2 * (b[3] - b[1]) / (b[2] - b[0]) + 1.6), layout="constrained")
    sc = _draw_map(ax, arrays["walls"], b, arrays["landmark_xy"], arrays["landmark_ids"], lm_yaw=arrays.get("landmark_yaw"))
    t_steps, tp = arrays["t"], arrays["true_pose"]
    replans = _replans(events)
    cmap = plt.get_cmap("plasma")
    norm = Normalize(replans[0]["t"], max(replans[-1]["t"], replans[0]["t"] + 1e-6)) if replans else Normalize(0, 1)
    for e in replans:
        col = cmap(0.85 * norm(e["t"]))
        truth = true_pose_at(t_steps, tp, e["t"])
        means, ids = np.array(e["means"]).reshape(-1, 3), list(e["ids"])
        for m, P, w in zip(means, np.array(e["covs"]).reshape(-1, 3, 3), np.array(e["weights"])):
            _visible_ellipse(ax, m, P, col, alpha=0.25 + 0.5 * w)
        for k, c in enumerate(e["candidates"]):
            mode = means[ids.index(c["mode_id"])] if c["mode_id"] in ids else truth
            p = as_driven(c["path"], mode, truth)
            if k == e["chosen"]:
                ax.plot(p[:, 0], p[:, 1], color=col, lw=2.4, zorder=6)
                ax.plot(p[-1, 0], p[-1, 1], marker="*", ms=13, color=col, mec="k", zorder=7)
            else:
                ax.plot(p[:, 0], p[:, 1], color="tab:green", lw=0.7, ls="--", alpha=0.45, zorder=2)
    ax.plot(tp[:, 0], tp[:, 1], color="tab:blue", lw=1.8, zorder=5)
    ax.plot(*tp[0, :2], "s", color="tab:blue", ms=8, mec="k", zorder=8)
    _pose_arrow(ax, tp[0], "tab:blue")
    ax.plot(*tp[-1, :2], "o", color="tab:blue", ms=8, mec="k", zorder=8)
    if len(arrays["mode_offsets"]) > 1:
        means, covs, w, _ = _modes_at(arrays, len(arrays["mode_offsets"]) - 2)
        if len(w):
            k = int(np.argmax(w))
            _visible_ellipse(ax, means[k], covs[k], "k", alpha=0.5, zorder=9)
            _pose_arrow(ax, means[k], "k", length=0.1)
    if sc is not None:
        fig.colorbar(sc, ax=ax, shrink=0.55, pad=0.01, label="copies of the landmark's id (red labels: unique)")
    if replans:
        fig.colorbar(ScalarMappable(norm, plt.get_cmap("plasma", 256).resampled(256)), ax=ax, shrink=0.55, pad=0.01,
                     label="replan time [s] (chosen plan, target, modes)")
    handles = [Line2D([], [], color="tab:blue", lw=1.8, label="true path"),
               Line2D([], [], marker="s", color="tab:blue", mec="k", ls="", ms=8, label="true start"),
               Line2D([], [], marker="o", color="tab:blue", mec="k", ls="", ms=8, label="true end"),
               Line2D([], [], marker="o", color="k", alpha=0.5, ls="", ms=9, label="final estimate (2 sigma)"),
               Line2D([], [], color=cmap(0.4), lw=2.4, label="chosen plan, as driven"),
               Line2D([], [], marker="*", color=cmap(0.4), mec="k", ls="", ms=11, label="its target"),
               Line2D([], [], color="tab:green", ls="--", lw=0.8, label="other candidates, as driven"),
               Line2D([], [], marker="o", color=cmap(0.4), alpha=0.5, ls="", ms=9,
                      label=f"modes at replans (2 sigma, >= {100 * MIN_AXIS:.1f} cm)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    s = summary
    ttl = (f"{s['world']} seed {s['seed']}, {s['planner']}: {s['initial_modes']} modes after initialization -> "
           + (f"localized {'correctly' if s['correct'] else 'WRONGLY'} at {s['time_to_localize_s']:.1f} s"
              if s["localized"] else "not localized")
           + f", {s['replans']} replans, {s['collisions']} collisions")
    ax.set_title(ttl, fontsize=10)
    # the episode it shows, in the file itself (the README's check that its picture is current)
    keys = ("world", "planner", "seed", "true_start", "initial_modes", "localized", "correct", "time_to_localize_s",
            "replans", "collisions")
    fig.savefig(out, dpi=120, metadata={"Description": json.dumps({k: s.get(k) for k in keys})})
    plt.close(fig)


def modes_figure(arrays, events, out: Path):
    """The number of modes from the prior's count (log axis), the largest weight and the true
    mode's weight against time, the replans marked."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    t = arrays["t"]
    n = arrays["mode_count"] if "mode_count" in arrays else np.diff(arrays["mode_offsets"])
    prior = next((e.get("prior_modes") for e in events if e["type"] == "init"), None)
    tt, nn = (np.concatenate([[0.0], t]), np.concatenate([[prior], n])) if prior else (t, n)
    wmax, wtrue = _true_weights(arrays)
    fig, ax1 = plt.subplots(figsize=(8, 3.8), layout="constrained")
    ax1.step(tt, np.maximum(nn, 1), where="post", color="tab:purple", lw=1.6, label="number of modes")
    ax1.set_yscale("log")
    ax1.yaxis.set_major_locator(LogLocator(base=10))
    ax1.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{int(round(v)):,}" if v >= 1 else ""))
    ax1.set_ylim(0.8, max(float(np.max(nn)), 2) * 1.5)
    ax1.set_xlabel("simulated time [s]")
    ax1.set_ylabel("number of modes", color="tab:purple")
    for i, e in enumerate(_replans(events)):
        ax1.axvline(e["t"], color="0.6", lw=0.8, ls=":", label="replans" if i == 0 else None)
    ax2 = ax1.twinx()
    ax2.plot(t, wmax, color="tab:orange", lw=1.3, label="largest weight")
    ax2.plot(t, wtrue, color="tab:green", lw=1.3, ls="--", label="the true mode's weight")
    ax2.axhline(0.99, color="tab:orange", ls=":", lw=0.8)
    ax2.set_ylabel("weight")
    ax2.set_ylim(0, 1.05)
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    ax1.set_title("modes (from the prior's count) and weights; dotted: 0.99, localized", fontsize=9)
    fig.savefig(out, dpi=130)
    plt.close(fig)


def episode_animation(arrays, events, out: Path, max_frames: int = 120, fps: int = 8, progress=None):
    """An animated GIF: the true robot and its detections, the modes as 2-sigma ellipses. The
    map and the legend are rendered once by matplotlib; each frame draws only what moves, with
    PIL, on a copy of that picture (re-rendering the whole figure per frame took 27-36 s).
    ``progress(i, n)`` is called per frame."""
    from matplotlib.lines import Line2D
    from PIL import Image, ImageDraw

    b = arrays["bounds"]
    t, tp = arrays["t"], arrays["true_pose"]
    frames = np.unique(np.linspace(0, len(t) - 1, min(max_frames, len(t))).astype(int))
    fig, ax = plt.subplots(figsize=(6, 6 * (b[3] - b[1]) / (b[2] - b[0]) + 0.9), dpi=90, layout="constrained")
    _draw_map(ax, arrays["walls"], b, arrays["landmark_xy"], arrays["landmark_ids"], label_unique=True)
    fig.legend(handles=[Line2D([], [], color="tab:blue", marker="o", mec="k", label="true robot and path"),
                        Line2D([], [], color="tab:red", marker="o", ls="", alpha=0.5, ms=8,
                               label="modes (2 sigma, opacity = weight)"),
                        Line2D([], [], color="gold", label="detections")],
               loc="outside lower center", ncol=3, fontsize=7, frameon=False)
    ax.set_title(" ", fontsize=9)
    fig.canvas.draw()
    background = Image.fromarray(np.asarray(fig.canvas.buffer_rgba()).copy()).convert("RGB")
    H = background.height
    to_px = ax.transData.transform
    title_xy = (int(ax.bbox.x0), int(H - ax.bbox.y1 - 16))
    plt.close(fig)

    def px(xy):
        q = to_px(np.asarray(xy, dtype=float).reshape(-1, 2))
        return [(float(x), float(H - y)) for x, y in q]

    dets = arrays["det_offsets"]
    counts = arrays["mode_count"] if "mode_count" in arrays else np.diff(arrays["mode_offsets"])
    ring = np.linspace(0, 2 * np.pi, 25)
    images = []
    for i, k in enumerate(frames):
        img = background.copy()
        d = ImageDraw.Draw(img, "RGBA")
        means, covs, w, _ = _modes_at(arrays, k)
        for j in np.argsort(-w)[:64]:
            vals, vecs = np.linalg.eigh(covs[j, :2, :2])
            radii = np.maximum(2.0 * np.sqrt(np.maximum(vals, 1e-12)), 0.04)  # visible at GIF size
            pts = means[j, :2][None] + ((vecs * radii) @ np.stack([np.cos(ring), np.sin(ring)])).T
            a = int(255 * (0.45 + 0.55 * float(w[j])))
            d.polygon(px(pts), fill=(214, 39, 40, a // 3), outline=(214, 39, 40, a))
            d.line(px([means[j, :2], means[j, :2] + 0.08 * np.array([np.cos(means[j, 2]), np.sin(means[j, 2])])]),
                   fill=(214, 39, 40, a), width=2)
        z = arrays["det_z"][dets[k]:dets[k + 1]]
        for r, q in zip(z[:, 0], tp[k, 2] + z[:, 1]):
            d.line(px([tp[k, :2], tp[k, :2] + r * np.array([np.cos(q), np.sin(q)])]), fill=(230, 184, 0, 255), width=1)
        if k > 0:
            d.line(px(tp[:k + 1, :2]), fill=(31, 119, 180, 255), width=2)
        (x, y), = px(tp[k, :2])
        d.ellipse([x - 4, y - 4, x + 4, y + 4], fill=(31, 119, 180, 255), outline=(0, 0, 0, 255))
        d.line(px([tp[k, :2], tp[k, :2] + 0.12 * np.array([np.cos(tp[k, 2]), np.sin(tp[k, 2])])]),
               fill=(31, 119, 180, 255), width=3)
        d.text(title_xy, f"t = {t[k]:.1f} s, {int(counts[k])} modes"
               + (f", largest weight {w.max():.2f}" if len(w) else ""), fill=(0, 0, 0, 255))
        images.append(img.convert("P", palette=Image.Palette.ADAPTIVE, colors=128))
        if progress:
            progress(i + 1, len(frames))
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def write_run_figures(run_dir: Path, animation: bool = True, progress=None) -> list[str]:
    """summary.png, modes.png and (with ``animation``) episode.gif from a run directory, each on
    its own: returns one line per figure that could not be drawn; the run's files are untouched."""
    from ..sim.log import load_log
    import json

    run_dir = Path(run_dir)
    arrays, events = load_log(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    figures = {"summary.png": lambda p: summary_figure(arrays, events, summary, p),
               "modes.png": lambda p: modes_figure(arrays, events, p)}
    if animation:
        figures["episode.gif"] = lambda p: episode_animation(arrays, events, p, progress=progress)
    from .replay import write_replay

    figures["replay.html"] = lambda p: write_replay(run_dir, p)
    errors = []
    for name, draw in figures.items():
        try:
            draw(run_dir / name)
        except Exception as e:  # a figure never costs the episode's files
            errors.append(f"{name} not written: {type(e).__name__}: {e}")
    return errors
