"""`m3p report DIR`: the benchmark's tables and plots, rebuilt from DIR/episodes.jsonl alone.

Success = localized on the correct mode (within 0.2 m and 0.3 rad) with no collision. Times to
localize and oracle ratios are over successful episodes. A 95% Wilson interval goes with every
success rate.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import os

import numpy as np
from scipy.stats import binomtest

from .bench import NO_FAULTS, read_episodes, world_title


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials (scipy.stats), clipped to [0, 1]
    and always containing k / n (the bound can land a rounding error past the rate)."""
    if n == 0:
        return (0.0, 1.0)
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    p = k / n
    return (min(max(0.0, float(ci.low)), p), max(min(1.0, float(ci.high)), p))


def _q(vals):
    v = np.asarray([x for x in vals if x is not None], dtype=float)
    if len(v) == 0:
        return None, None, None
    return tuple(float(x) for x in np.percentile(v, [25, 50, 75]))


def time_all(rs) -> dict | None:
    """Mean, median and 90th percentile of the time to localize over every episode of ``rs``,
    an episode that failed (not localized, wrong, a contact, an error) counted at its time
    limit, so that no planner looks fast by failing its slow seeds."""
    t = [r["time_to_localize_s"] if success(r) else r.get("max_time_s", r.get("sim_time_s", 0.0)) for r in rs]
    t = np.asarray([x for x in t if x is not None], dtype=float)
    if len(t) == 0:
        return None
    return {"mean": float(t.mean()), "median": float(np.median(t)), "p90": float(np.percentile(t, 90))}


def success(r) -> bool:
    """An episode's success: localized correctly without a contact."""
    return bool(r.get("correct")) and r.get("collisions", 1) == 0 and "error" not in r


def label(r) -> str:
    """The planner's name, with what differs from the default settings: the true robot's
    faults, the path planner, the weight model, a kidnapping, the parameters of --config."""
    f = [(k, r.get(k, d)) for k, d in NO_FAULTS.items() if r.get(k, d) != d]
    short = {"p_miss": "miss", "false_positive_rate": "fp", "noise_scale": "noise x"}
    tags = [f"{short[k]}{'' if k == 'noise_scale' else ' '}{v:g}" for k, v in f]
    if r.get("path_planner", "grid") != "grid":
        tags.append(r["path_planner"])
    if r.get("weight_model", "detection") != "detection":
        tags.append(f"{r['weight_model']} weights")
    if r.get("kidnap_at") is not None:
        tags.append(f"kidnapped at {r['kidnap_at']:g} s")
    for section, values in sorted((r.get("config") or {}).items()):
        tags += [f"{section}.{k}={_value(v)}" for k, v in sorted(values.items())]
    return r["planner"] + (" (" + ", ".join(tags) + ")" if tags else "")


def _value(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else (f"{v:g}" if isinstance(v, float) else str(v))


def summarize(records) -> dict:
    """{world: {planner label: stats}} in first-seen order."""
    groups = defaultdict(lambda: defaultdict(list))
    for r in records:
        groups[r["world"]][label(r)].append(r)
    out = {}
    for w, byp in groups.items():
        out[w] = {}
        for p, rs in byp.items():
            ok = [r for r in rs if success(r)]
            ran = [r for r in rs if "error" not in r]
            per_replan = [r["planning_wall_s"] / r["replans"] for r in ran if r.get("replans")]
            lo, hi = wilson(len(ok), len(rs))
            t = _q(r["time_to_localize_s"] for r in ok)
            ratio = _q(r.get("oracle_ratio") for r in ok)
            out[w][p] = {
                "episodes": len(rs), "successes": len(ok), "errors": len(rs) - len(ran),
                "success_rate": len(ok) / len(rs) if rs else 0.0, "success_ci95": [lo, hi],
                "wrong_mode": sum(1 for r in ran if r.get("localized") and not r.get("correct")),
                "not_localized": sum(1 for r in ran if not r.get("localized")),
                "time_to_localize_q": t, "oracle_ratio_q": ratio, "time_all": time_all(rs),
                "path_length_q": _q(r.get("path_length_m") for r in ran),
                "replans_q": _q(r.get("replans") for r in ran),
                "collisions": int(sum(r.get("collisions", 0) for r in ran)),
                "episodes_with_collision": sum(1 for r in ran if r.get("collisions", 0) > 0),
                "replan_wall_q": _q(per_replan),
                # the kidnap detector in these (ordinary) runs: alarms while the truth was held
                "false_alarms": int(sum(r.get("false_alarms", 0) for r in ran)),
                "sim_hours": float(sum(r.get("sim_time_s", 0.0) for r in ran)) / 3600.0,
                "reinits": int(sum(r.get("reinits", 0) for r in ran)),
                # the final estimate's certificate (episodes that record it)
                "certificate_recorded": sum(1 for r in ran if "certified" in r),
                "certified_correct": sum(1 for r in ran if r.get("certified") and r.get("correct")),
                "certified_wrong": sum(1 for r in ran if r.get("certified") and r.get("localized")
                                       and not r.get("correct")),
                "correct": sum(1 for r in ran if r.get("correct")),
            }
    return out


def bench_json(stats) -> dict:
    """The per-world, per-planner figures of ``m3p bench --json``."""
    return {"worlds": {w: {"planners": {p: {
        "episodes": s["episodes"], "success_rate": round(s["success_rate"], 4),
        "median_time_to_localize_s": s["time_to_localize_q"][1],
        **{f"{k}_time_all_s": (None if s["time_all"] is None else round(s["time_all"][k], 3))
           for k in ("mean", "median", "p90")},
        "wrong_mode": s["wrong_mode"],
        "median_oracle_ratio": s["oracle_ratio_q"][1], "collisions": s["collisions"],
        "median_replan_wall_s": s["replan_wall_q"][1],
        "false_alarms_per_hour": _per_hour(s)} for p, s in byp.items()}} for w, byp in stats.items()}}


def _per_hour(s):
    return round(s["false_alarms"] / s["sim_hours"], 3) if s["sim_hours"] > 0 else None


def _all(t) -> str:
    return "n/a" if t is None else f"{t['mean']:.1f} / {t['median']:.1f} / {t['p90']:.1f}"


def _fmt(q, unit="", nd=1):
    if q is None or q[1] is None:
        return "n/a"
    return f"{q[1]:.{nd}f}{unit} [{q[0]:.{nd}f}, {q[2]:.{nd}f}]"


@dataclass
class Report:
    stats: dict  # {world: {planner label: stats}}, as summarize
    figure_errors: list = field(default_factory=list)  # one line per figure that could not be drawn


def write_report(directory: Path, command: str | None = None, add_to_previous: bool = False) -> Report:
    """report.md first, then each plot on its own: a figure that fails is named in the
    returned ``figure_errors`` (and in report.md) and costs nothing else. ``command``: the
    command that made the episodes (None: keep the earlier report's, as `m3p report DIR`
    does); ``add_to_previous``: it added episodes to a directory that had some, so the earlier
    report's commands are kept before it (each once)."""
    directory = Path(directory)
    records = read_episodes(directory / "episodes.jsonl")
    previous = _previous_commands(directory / "report.md")
    if command is None:
        command = previous
    elif add_to_previous and previous:
        command = previous if command in previous.split("\n") else previous + "\n" + command
    stats = summarize(records)
    lines = _report_lines(stats, records, command)
    (directory / "report.md").write_text("\n".join(lines))
    (directory / "report.html").write_text(_report_html(directory, stats, records, command))
    errors = []
    for name, draw in FIGURES.items():
        try:
            draw(directory / name, records, stats)
        except Exception as e:  # a figure never costs the report or the episodes
            errors.append(f"{name} not written: {type(e).__name__}: {e}")
    if errors:
        lines += ["Figures that could not be drawn:", ""] + [f"- {e}" for e in errors] + [""]
        (directory / "report.md").write_text("\n".join(lines))
    return Report(stats, errors)


def _report_html(directory, stats, records, command) -> str:
    """report.html: the tables, the plots beside it, and a link to every episode's replay that
    was kept (``m3p bench --keep-runs``)."""
    from html import escape

    head = ["planner", "episodes", "success (95% CI)", "wrong mode", "not localized", "time to localize s",
            "ratio to oracle", "path m", "replans", "collisions", "planning s / replan"]
    out = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>m3p benchmark report</title><style>",
           "body{font:13px system-ui,sans-serif;margin:16px}table{border-collapse:collapse}"
           "td,th{border:1px solid #ddd;padding:3px 6px;text-align:right}th{background:#f2f2f2}"
           "td:first-child{text-align:left}img{max-width:100%;margin:6px 0}.ok{color:#1a7f37}.bad{color:#c0392b}",
           "</style></head><body><h1>Benchmark report</h1>",
           f"<p>{len(records)} episodes from episodes.jsonl. Success: localized on the correct mode (0.2 m, "
           "0.3 rad) with no collision; median [quartiles], times and ratios over the successes.</p>"]
    if command:
        out.append(f"<pre>{escape(command)}</pre>")
    out += [f"<p>{escape(line)}</p>" for line in _made_with(records) if line]
    for w, byp in stats.items():
        out.append(f"<h2>{escape(world_title(w))}</h2><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>")
        for p in _order(byp):
            st = byp[p]
            lo, hi = st["success_ci95"]
            cells = [p, st["episodes"], f"{100 * st['success_rate']:.0f}% ({100 * lo:.0f}-{100 * hi:.0f}%)",
                     st["wrong_mode"], st["not_localized"], _fmt(st["time_to_localize_q"]), _fmt(st["oracle_ratio_q"]),
                     _fmt(st["path_length_q"], nd=2), _fmt(st["replans_q"], nd=0),
                     f"{st['collisions']} in {st['episodes_with_collision']} ep.", _fmt(st["replan_wall_q"], nd=3)]
            out.append("<tr>" + "".join(f"<td>{escape(str(c))}</td>" for c in cells) + "</tr>")
        out.append("</table>")
        kept = [r for r in records if r["world"] == w and r.get("run_dir")
                and (Path(r["run_dir"]) / "replay.html").exists()]
        if kept:
            out.append("<p>Replays:</p><ul>")
            for p in _order({label(r) for r in kept}):
                links = []
                for r in sorted((r for r in kept if label(r) == p), key=lambda r: r["seed"]):
                    href = escape(os.path.relpath(Path(r["run_dir"]) / "replay.html", directory))
                    cls = "ok" if success(r) else "bad"
                    links.append(f"<a class='{cls}' href='{href}'>{r['seed']}</a>")
                out.append(f"<li>{escape(p)}: seeds " + " ".join(links) + " (green: success)</li>")
            out.append("</ul>")
    for f in ("success.png", "time_to_localize.png", "planning_time.png"):
        out.append(f"<div><img src='{f}' alt='{f}'></div>")
    out.append("</body></html>")
    return "\n".join(out)


def _previous_commands(report_md: Path) -> str | None:
    """The command block of an earlier report.md (as :func:`_report_lines` writes it: one
    command a line), or None."""
    try:
        lines = report_md.read_text().split("\n")
    except OSError:
        return None
    if len(lines) > 4 and lines[2] in ("Command:", "Commands:") and lines[4] == "```":
        end = lines.index("```", 5) if "```" in lines[5:] else None
        return "\n".join(lines[5:end]) if end else None
    return None


def _made_with(records) -> list[str]:
    """One line per install that ran episodes (each record's ``software``), with its count: a
    table whose episodes came from two installs says so (they can round differently)."""
    seen = {}
    for r in records:
        sw = r.get("software")
        key = None if not sw else (f"m3p {sw.get('m3p')}, Python {sw.get('python')}, numpy {sw.get('numpy')}, "
                                   f"scipy {sw.get('scipy')}, numba {sw.get('numba')}, {sw.get('machine')}, "
                                   f"{sw.get('cpu')}")
        seen[key] = seen.get(key, 0) + 1
    lines = [f"Made with {k}: {_episodes(n)}." for k, n in seen.items() if k is not None]
    if None in seen:
        lines.append(f"{_episodes(seen[None])} of this table did not record what made them (run before m3p "
                     "recorded it).")
    return lines + [""] if lines else []


def _episodes(n: int) -> str:
    return f"{n} episode" + ("" if n == 1 else "s")


def _report_lines(stats, records, command):
    lines = ["# Benchmark report", ""]
    if command:
        lines += ["Commands:" if "\n" in command else "Command:", "", "```", command, "```", ""]
    lines += [f"{len(records)} episodes from `episodes.jsonl`. Success: localized on the correct mode "
              "(0.2 m, 0.3 rad) with no collision. Median [quartiles]; times and oracle ratios over "
              "successful episodes; the oracle is initialization plus the shortest travel to a pose that "
              "tells the true hypothesis apart from every other (a lower bound). False alarms: the kidnap "
              "detector firing while a mode still held the truth, per hour of simulated time. All episodes: "
              "the mean, median and 90th percentile of the time to localize over every episode, a failed "
              "one counted at its time limit.", ""]
    lines += _made_with(records)
    for w, byp in stats.items():
        lines += [f"## {world_title(w)}", "",
                  "| planner | episodes | success (95% CI) | wrong mode | not localized | time to localize s "
                  "| ratio to oracle | path m | replans | collisions | planning s / replan "
                  "| false alarms (per h) | all episodes: mean / median / p90 s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for p, s in ((p, byp[p]) for p in _order(byp)):
            lo, hi = s["success_ci95"]
            lines.append(
                f"| {p} | {s['episodes']} | {100 * s['success_rate']:.0f}% ({100 * lo:.0f}-{100 * hi:.0f}%) "
                f"| {s['wrong_mode']} | {s['not_localized']} | {_fmt(s['time_to_localize_q'])} "
                f"| {_fmt(s['oracle_ratio_q'])} | {_fmt(s['path_length_q'], nd=2)} | {_fmt(s['replans_q'], nd=0)} "
                f"| {s['collisions']} in {s['episodes_with_collision']} ep. | {_fmt(s['replan_wall_q'], nd=3)} "
                f"| {s['false_alarms']} ({_per_hour(s) if s['sim_hours'] else 'n/a'}) | {_all(s['time_all'])} |")
            if s["errors"]:
                lines[-1] += f" ({s['errors']} errors)"
        lines.append("")
        certs = [(p, byp[p]) for p in _order(byp) if byp[p]["certificate_recorded"]]
        if certs:
            lines += ["Certificates against the map's look-alikes (`certified`: the final estimate's): "
                      + "; ".join(f"{p}: {s['certified_correct']} of {s['correct']} correct certified, "
                                  f"{s['certified_wrong']} of {s['wrong_mode']} wrong certified" for p, s in certs), ""]
    lines += ["![success](success.png)", "", "![time to localize](time_to_localize.png)", "",
              "![planning time](planning_time.png)", ""]
    return lines


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _order(labels):
    """Planners in one order in every world (m3p, then the baselines), each fault-free run
    before its faulty ones."""
    from .planning.registry import PLANNERS

    def key(lab):
        base = lab.split(" (")[0]
        return (PLANNERS.index(base) if base in PLANNERS else len(PLANNERS), base, " (" in lab, lab)

    return sorted(labels, key=key)


def _tick(lab: str, n: int) -> str:
    """A label for an axis tick: the planner, then each of its settings on a line of its own (a
    parameter by its name alone), then the episode count."""
    name, _, tags = lab.partition(" (")
    lines = [name] + [t.split(".", 1)[-1] if "=" in t else t for t in tags.rstrip(")").split(", ") if t]
    return "\n".join(lines + [f"n={n}"])


def _legend_text(lab: str, n: int) -> str:
    """A label for a legend: the tick's lines (:func:`_tick`) as wrapped text."""
    import textwrap

    first, *rest = _tick(lab, n).split("\n")
    return textwrap.fill(first + (" (" + ", ".join(rest[:-1]) + ")" if rest[:-1] else "") + f" ({rest[-1]})", 44)


def _panel_width(stats) -> float:
    """Inches per world's panel: room for its ticks, wider where labels carry settings."""
    n = max(len(v) for v in stats.values()) + 1
    tall = any(" (" in p for v in stats.values() for p in v)
    return max(4.8, (1.45 if tall else 0.8) * n)


def _success_plot(path, records, stats):
    plt = _pyplot()
    worlds = list(stats)
    fig, axes = plt.subplots(1, len(worlds), figsize=(_panel_width(stats) * len(worlds), 3.8), squeeze=False,
                             layout="constrained")
    for ax, w in zip(axes[0], worlds):
        ps = _order(stats[w])
        rate = np.array([100 * stats[w][p]["success_rate"] for p in ps])
        ci = 100 * np.array([stats[w][p]["success_ci95"] for p in ps]).reshape(-1, 2)
        err = np.maximum(0.0, [rate - ci[:, 0], ci[:, 1] - rate])  # the interval holds the rate
        x = np.arange(len(ps))
        ax.bar(x, rate, yerr=err, capsize=4, color=["tab:green" if p == "m3p" else "tab:blue" for p in ps], alpha=0.8)
        ax.set_xticks(x, [_tick(p, stats[w][p]["episodes"]) for p in ps], fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_title(f"{world_title(w)}: success (95% Wilson)", fontsize=10)
        ax.set_ylabel("% of episodes")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _time_plot(path, records, stats):
    """Time to localize of the successes, per planner, beside the oracle bound of the same seeds."""
    plt = _pyplot()
    worlds = list(stats)
    fig, axes = plt.subplots(1, len(worlds), figsize=(_panel_width(stats) * len(worlds), 3.8), squeeze=False,
                             layout="constrained")
    for ax, w in zip(axes[0], worlds):
        ps = _order(stats[w])
        data = [[r["time_to_localize_s"] for r in records if r["world"] == w and label(r) == p and success(r)]
                for p in ps]
        seeds = {r["seed"] for r in records if r["world"] == w}
        oracle = sorted({(r["seed"], r["oracle_time_s"]) for r in records
                         if r["world"] == w and r.get("oracle_time_s") is not None and r["seed"] in seeds})
        data = [[t for _, t in oracle]] + data
        names = ["oracle bound"] + ps
        pos = [i for i, d in enumerate(data) if d]
        if pos:
            bp = ax.boxplot([data[i] for i in pos], positions=pos, widths=0.6, showfliers=True, patch_artist=True)
            for i, box in zip(pos, bp["boxes"]):
                box.set_facecolor("0.85" if i == 0 else ("#b7e4b7" if names[i] == "m3p" else "#c6dbef"))
        ax.set_xticks(range(len(names)), [_tick(n, len(d)) for n, d in zip(names, data)], fontsize=7)
        ax.set_title(f"{world_title(w)}: time to localize (successes)", fontsize=10)
        ax.set_ylabel("simulated s")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _planning_time_plot(path, records, stats):
    plt = _pyplot()
    labels = _order({label(r) for r in records})
    tall = any(" (" in p for p in labels)
    fig, ax = plt.subplots(figsize=(9 if tall else 6, 4), layout="constrained")
    for p in labels:
        pts = np.array([x for r in records if label(r) == p for x in r.get("replan_detail", [])], dtype=float)
        if len(pts):
            ax.scatter(pts[:, 0], np.maximum(pts[:, 1], 1e-4), s=8, alpha=0.5, label=_legend_text(p, len(pts)))
    ax.set_yscale("log")
    ax.set_xlabel("modes at replan")
    ax.set_ylabel("replan wall time, s (log)")
    ax.set_title("planning time against number of modes: "
                 + ", ".join(world_title(w) for w in stats), fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0)) if tall else ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIGURES = {"success.png": _success_plot, "time_to_localize.png": _time_plot,
           "planning_time.png": _planning_time_plot}
