"""Figures of a study and the report section with the conclusions its numbers support."""
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from .figures import plt, _save


def _ok(rows):
    return [r for r in rows if r["status"] == "ok"]


def _groups(rows, key):
    out = defaultdict(list)
    for r in rows:
        out[r.get(key)].append(r)
    return dict(sorted(out.items(), key=lambda kv: (str(type(kv[0])), kv[0] if kv[0] is not None else 0)))


def _fmt(x):
    if x is None:
        return "-"
    if isinstance(x, float):
        if math.isinf(x):
            return "inf"
        return f"{x:.4g}"
    return str(x)


def histogram(study, rows, fig, out_dir):
    x, group = fig["x"], fig.get("group")
    ok = _ok(rows)
    f, ax = plt.subplots(figsize=(7.5, 4.2))
    summary = {"kind": "histogram", "x": x, "group": group, "file": fig["file"], "groups": {}}
    allx = np.array([r[x] for r in ok])
    bins = np.linspace(allx.min(), allx.max(), 41) if len(allx) and allx.max() > allx.min() else 20
    for g, rs in _groups(ok, group).items():
        v = np.array([r[x] for r in rs])
        ax.hist(v, bins=bins, alpha=0.6, label=f"{group} = {_fmt(g)}")
        summary["groups"][_fmt(g)] = {"n": len(v), "mean": float(v.mean()), "std": float(v.std()),
                                      "min": float(v.min()), "max": float(v.max()),
                                      "max_abs": float(np.abs(v).max())}
    ax.set_xlabel(x)
    ax.set_ylabel("runs")
    ax.set_title(fig.get("title", study.name), fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _save(f, Path(out_dir) / fig["file"])
    return summary


def lines(study, rows, fig, out_dir):
    x, ys, group = fig["x"], fig.get("y", []), fig.get("group")
    ys = [ys] if isinstance(ys, str) else ys
    ok = _ok(rows)
    f, axes = plt.subplots(len(ys), 1, figsize=(7.5, 2.6 * len(ys)), sharex=True, squeeze=False)
    summary = {"kind": "lines", "x": x, "y": ys, "group": group, "file": fig["file"], "groups": {}}
    for g, rs in _groups(ok, group).items():
        by_x = defaultdict(list)
        for r in rs:
            by_x[r[x]].append(r)
        xs = sorted(by_x)
        gsum = {}
        for ax, y in zip(axes[:, 0], ys):
            means = [float(np.mean([r[y] for r in by_x[v]])) for v in xs]
            ax.plot(xs, means, "o-", ms=3, label=f"{group} = {_fmt(g)}")
            ax.set_ylabel(y, fontsize=8)
            ax.grid(True, alpha=0.3)
            gsum[y] = {"min": min(means), "max": max(means), "spread": max(means) - min(means),
                       "at_min_x": means[0], "at_max_x": means[-1]}
        summary["groups"][_fmt(g)] = gsum
    axes[0, 0].set_title(fig.get("title", study.name), fontsize=10)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel(x)
    _save(f, Path(out_dir) / fig["file"])
    return summary


def loglog(study, rows, fig, out_dir):
    x, y, group = fig["x"], fig["y"], fig.get("group")
    fit_below = fig.get("fit_below", math.inf)
    f, ax = plt.subplots(figsize=(7.5, 4.5))
    summary = {"kind": "loglog", "x": x, "y": y, "group": group, "file": fig["file"], "groups": {}}
    for g, rs in _groups(rows, group).items():
        rs = sorted(rs, key=lambda r: r[x])
        good = [r for r in rs if r["status"] == "ok" and r.get("stable")]
        bad = [r for r in rs if not (r["status"] == "ok" and r.get("stable"))]
        line, = ax.loglog([r[x] for r in good], [r[y] for r in good], "o-", ms=4,
                          label=f"{group} = {_fmt(g)}")
        if bad:
            ax.loglog([r[x] for r in bad], [max(r.get(y) or 1.0, 1e-12) if r["status"] == "ok" else 1.0
                                            for r in bad], "x", color=line.get_color(), ms=8,
                      label=f"unstable / failed ({_fmt(g)})")
        fit = defaultdict(list)
        for r in good:
            if r[x] <= fit_below:
                fit[r[x]].append(r[y])
        order = None
        if len(fit) >= 2:                     # a slope needs two distinct x
            xs = sorted(fit)
            order = float(np.polyfit(np.log(xs), np.log([np.mean(fit[v]) for v in xs]), 1)[0])
        first_bad = next((r[x] for r in rs if not (r["status"] == "ok" and r.get("stable"))), None)
        last_good = max((r[x] for r in good if first_bad is None or r[x] < first_bad), default=None)
        summary["groups"][_fmt(g)] = {"order": order, "fit_below": fit_below,
                                      "largest_stable": last_good, "first_unstable": first_bad,
                                      "errors": {str(r[x]): r.get(y) for r in good}}
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(fig.get("title", study.name), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    _save(f, Path(out_dir) / fig["file"])
    return summary


def draw(study, rows, fig, out_dir):
    return {"histogram": histogram, "lines": lines, "loglog": loglog}[fig["kind"]](study, rows, fig, out_dir)


def _failures(s, rows):
    """Failed or unstable runs per group of a figure, with the smallest x where they start."""
    out = []
    group, x = s.get("group"), s.get("x")
    for g, rs in _groups(rows, group).items():
        bad = [r for r in rs if r["status"] != "ok"]
        if bad:
            first = min((r.get(x) for r in bad if isinstance(r.get(x), (int, float))), default=None)
            where = f", from {x} = {_fmt(first)} on" if first is not None and x not in (None, "") and \
                all(r.get(x) is not None for r in bad) else ""
            out.append(f"{group} = {_fmt(g)}: {len(bad)} of {len(rs)} runs failed{where} "
                       f"(see the error column of the table).")
    return out


def _conclusions(s, rows=()):
    out = _failures(s, rows) if s["kind"] != "loglog" else []
    if s["kind"] == "histogram":
        for g, v in s["groups"].items():
            out.append(f"{s['group']} = {g}: {s['x']} has mean {v['mean']:.4g} (std {v['std']:.3g}), "
                       f"range [{v['min']:.4g}, {v['max']:.4g}], largest |{s['x']}| {v['max_abs']:.3g} "
                       f"over {v['n']} runs.")
        if len(s["groups"]) == 2:
            (g1, a), (g2, b) = s["groups"].items()
            ratio = a["max_abs"] / b["max_abs"] if b["max_abs"] > 0 else math.inf
            out.append(f"The largest |{s['x']}| is {_fmt(ratio)} times larger with {s['group']} = {g1} "
                       f"than with {s['group']} = {g2}.")
    elif s["kind"] == "lines":
        for y in s["y"]:
            spreads = {g: v[y]["spread"] for g, v in s["groups"].items()}
            parts = ", ".join(f"{s['group']} = {g}: {v[y]['min']:.4g} .. {v[y]['max']:.4g} "
                              f"(at {s['x']} min/max: {v[y]['at_min_x']:.4g} / {v[y]['at_max_x']:.4g})"
                              for g, v in s["groups"].items())
            most = max(spreads, key=spreads.get)
            out.append(f"{y} across {s['x']}: {parts}; it depends most on {s['x']} for "
                       f"{s['group']} = {most} (spread {spreads[most]:.3g}).")
    else:
        for g, v in s["groups"].items():
            order = "-" if v["order"] is None else f"{v['order']:.3f}"
            out.append(f"{s['group']} = {g}: fitted order {order} for {s['x']} <= {_fmt(v['fit_below'])}; "
                       f"stable up to {s['x']} = {_fmt(v['largest_stable'])}, "
                       + (f"unstable or failed from {_fmt(v['first_unstable'])}." if v["first_unstable"]
                          is not None else "stable over the whole range."))
    return out


def section(study, rows, summaries):
    failed = [r for r in rows if r["status"] != "ok"]
    lines = [f"### Study `{study.name}`", "", study.description, "",
             f"{len(rows)} runs ({len(failed)} failed), table `studies/{study.name}/results.csv`.", ""]
    for s in summaries:
        lines += [f"![{study.name}](studies/{study.name}/{s['file']})", ""]
        lines += [f"- {c}" for c in _conclusions(s, rows)]
        lines.append("")
    if failed:
        reasons = defaultdict(int)
        for r in failed:
            reasons[r["error"][:120]] += 1
        lines += ["Failed runs (first line of the error):", ""]
        lines += [f"- {n} x {msg}" for msg, n in reasons.items()]
        lines.append("")
    return "\n".join(lines) + "\n"
