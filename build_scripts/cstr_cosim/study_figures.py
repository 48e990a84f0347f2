"""Figures of a study, and the numbers each one summarizes (the report's prose about them is
:mod:`.report_text`).

Every figure marks the failed runs (an "x" at the axis edge, legend entry "failed runs"),
labels axes and legends readably (:mod:`.labels`; the raw column names stay in the report
text), chooses log / symlog axes from the data, and draws a histogram's groups in panels
of their own so that a narrow group does not dwarf a wide one.
"""

import math
import statistics
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator, NullLocator
from matplotlib.transforms import blended_transform_factory

from . import labels as L
from .figures import plt, save_png, set_title
from .row_status import RowStatus

FAILED_LABEL = "failed runs"
_FAILED_STYLE = {"marker": "x", "ls": "none", "ms": 8, "mew": 1.8, "clip_on": False, "zorder": 5}


def _ok(rows):
    return [r for r in rows if r.get("status") == RowStatus.OK]


def _title(f, study, fig):
    set_title(f, fig.get("title") or f"{study.name}: {study.description}")


def _legend(ax, handles=None, title=None):
    kw = {"handles": handles} if handles is not None else {}
    return ax.legend(
        fontsize=7.5,
        title=title,
        title_fontsize=7.5,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        frameon=False,
        **kw,
    )


# --- axis scales -------------------------------------------------------------------------------


def scale_for(values, spaced=False):
    """``("linear" | "log" | "symlog", linthresh)`` for finite ``values``: log when the
    positive values span more than two decades (or, for the x values of a sweep, more than
    one decade spaced more evenly in log than in linear), symlog when zero or negative
    values come with them (linear below the smallest nonzero magnitude)."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    nz = np.abs(v[v != 0])
    if nz.size < 2:
        return "linear", None
    lo, hi = nz.min(), nz.max()
    decades = math.log10(hi / lo) if lo > 0 else 0.0
    wide = decades > 2
    if not wide and spaced and decades > 1:
        u = np.unique(nz)
        if u.size >= 3:
            u = [float(x) for x in u]
            lin = [b - a for a, b in zip(u, u[1:])]
            lg = [math.log10(b) - math.log10(a) for a, b in zip(u, u[1:])]
            wide = _spread(lg) < _spread(lin)
    if not wide:
        return "linear", None
    if np.all(v > 0):
        return "log", None
    return "symlog", float(lo)


def _apply_scale(ax, axis, scale):
    kind, thresh = scale
    setter = ax.set_xscale if axis == "x" else ax.set_yscale
    if kind == "symlog":
        setter("symlog", linthresh=10.0 ** math.floor(math.log10(thresh)), linscale=0.6)
    elif kind == "log":
        setter("log")


class XAxis:
    """Positions for x values: numbers as they are (infinite ones one step beyond the finite
    ones, ticked "∞" or e.g. "none (unlimited)"), anything else as categories."""

    def __init__(self, key, values):
        self.key = key
        vals = sorted({v for v in values if v is not None}, key=L.sort_key)
        nums = [v for v in vals if L.is_number(v)]
        self.categorical = len(nums) < len(vals)
        self.ticks = None
        if self.categorical:
            self.pos = {v: float(i) for i, v in enumerate(vals)}
            self.scale = ("linear", None)
            self.ticks = (list(self.pos.values()), [L.value(key, v) for v in vals])
            return
        finite = [float(v) for v in nums if np.isfinite(float(v))]
        self.scale = scale_for(finite, spaced=True)
        self.pos = {v: float(v) for v in nums if np.isfinite(float(v))}
        infs = [v for v in nums if not np.isfinite(float(v))]
        if infs:
            uniq = sorted(set(finite))
            if not uniq:
                lo, hi, beyond = 0.0, 1.0, 1.0
            elif self.scale[0] == "log":
                lo, hi = uniq[0], uniq[-1]
                beyond = hi * (hi / lo) ** (1 / max(1, len(uniq) - 1)) if hi > lo else hi * 2
            else:
                lo, hi = uniq[0], uniq[-1]
                step = (hi - lo) / max(1, len(uniq) - 1) if hi > lo else max(abs(hi), 1.0)
                beyond = hi + step
            for v in infs:
                f = float(v)
                if math.isnan(f):
                    continue
                self.pos[v] = beyond if f > 0 else (lo - (beyond - hi) if self.scale[0] != "log" else lo / 2)
        if infs or (self.scale[0] != "linear" and len(self.pos) <= 10):  # tick every value
            ticks = sorted(self.pos.items(), key=lambda kv: kv[1])
            self.ticks = ([p for _, p in ticks], [L.value(key, v) for v, _ in ticks])

    def __call__(self, v):
        return self.pos.get(v, math.nan)

    def apply(self, ax, label=True):
        _apply_scale(ax, "x", self.scale)
        if self.ticks is not None:
            ax.set_xticks(
                self.ticks[0],
                self.ticks[1],
                fontsize=8,
                rotation=20 if self.categorical and len(self.ticks[0]) > 3 else 0,
            )
            ax.xaxis.set_minor_locator(NullLocator())
        if label:
            ax.set_xlabel(L.axis_label(self.key))


def _mark_failed(ax, xs, color, label):
    """The failed runs at ``xs`` (data x) as "x" markers on the top edge of ``ax``."""
    if not len(xs):
        return None
    tr = blended_transform_factory(ax.transData, ax.transAxes)
    (line,) = ax.plot(xs, [1.0] * len(xs), transform=tr, color=color, label=label, **_FAILED_STYLE)
    line.set_gid("failed-runs")
    return line


def _bottom_legend(f, ax, title=None):
    """One legend for the figure, under its axes (it never covers data)."""
    handles, texts = ax.get_legend_handles_labels()
    longest = max((len(t) for t in texts), default=0)
    ncol = 1 if longest > 45 else min(4 if longest <= 30 else 2, max(1, len(texts)))
    return f.legend(
        handles, texts, loc="outside lower center", ncol=ncol, fontsize=8, title=title, title_fontsize=8, frameon=False
    )


def _failed_label(group, glabel):
    return FAILED_LABEL if group is None else f"{FAILED_LABEL}, {glabel}"


def _failed_note(ax, n, label=FAILED_LABEL):
    """A failed-runs marker for a figure whose failed runs have no x to be drawn at: one "x"
    at the top right corner, with the count in the legend."""
    (line,) = ax.plot(
        [0.985], [1.0], transform=ax.transAxes, color="k", label=f"{label}: {n} (no value)", **_FAILED_STYLE
    )
    line.set_gid("failed-runs")
    return line


# --- histogram -------------------------------------------------------------------------------


def _finite(vals):
    v = np.array([L.as_float(x) for x in vals], dtype=float)
    return v[np.isfinite(v)], int((~np.isfinite(v)).sum())


def histogram(study, rows, fig, out_dir):
    """One panel per group, each with its own bins; panels share the x range only when the
    groups' ranges are alike (within a factor of 10 and overlapping)."""
    x, group = fig["x"], fig.get("group")
    summary = {
        "kind": "histogram",
        "x": x,
        "group": group,
        "file": fig["file"],
        "groups": {},
        "x_label": L.axis_label(x),
        "group_label": L.legend_title(group),
    }
    groups = L.grouped(rows, group)
    data = {}
    for g, rs in groups.items():
        vals, nonfinite = _finite([r.get(x) for r in _ok(rs)])
        data[g] = (vals, nonfinite, len([r for r in rs if r.get("status") != RowStatus.OK]))
    spans = [(v.min(), v.max()) for v, _, _ in data.values() if v.size]
    share = _alike(spans)
    n = max(1, len(groups))
    f, axes = plt.subplots(n, 1, figsize=(9.0, 1.0 + 2.1 * n), squeeze=False, layout="constrained", sharex=share)
    _title(f, study, fig)
    summary["shared_x"] = share
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (ax, (g, (v, nonfinite, failed))) in enumerate(zip(axes[:, 0], data.items())):
        panel = (i, n, colors[i % len(colors)], L.group(group, g), share, spans)
        summary["groups"][L.fmt(g)] = _histogram_panel(ax, panel, v, nonfinite, failed, x, group)
    save_png(f, Path(out_dir) / fig["file"])
    return summary


def _alike(spans):
    """Whether groups' ranges ``spans`` are alike (widths within a factor of 10, overlapping)."""
    widths = [hi - lo for lo, hi in spans]
    return (
        bool(spans)
        and (max(widths) <= 10 * min(widths) if min(widths) > 0 else max(widths) == 0)
        and max(lo for lo, _ in spans) <= min(hi for _, hi in spans)
    )


def _histogram_panel(ax, panel, v, nonfinite, failed, x, group):
    """One group's panel (``panel``: its index, the panels' number, its colour and label,
    whether the x range is shared, the groups' ranges); returns its summary."""
    i, n, color, glabel, share, spans = panel
    if v.size:
        lo, hi = (min(a for a, _ in spans), max(b for _, b in spans)) if share else (v.min(), v.max())
        if hi > lo:
            bins = np.linspace(lo, hi, 41)
        else:
            half = max(abs(lo) * 1e-3, 1e-12)
            bins = np.linspace(lo - half, lo + half, 3)
        ax.hist(v, bins=bins, color=color, alpha=0.75, label=glabel)
        stats = f"{v.size} runs{f' ({failed} failed)' if failed else ''}, mean {_mean(v):.3g}, std {_std(v):.3g}"
    else:
        ax.plot([], [], color=color, label=glabel)
        stats = "no value"
        ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center", fontsize=8)
    own = "" if share or n == 1 else " (x range of its own)"
    ax.set_title(f"{glabel}: {stats}{own}", fontsize=8.5, loc="left")
    ax.yaxis.set_major_locator(MaxNLocator(nbins=6, integer=True))
    if nonfinite:
        ax.plot([], [], ls="none", marker="", label=f"non-finite values: {nonfinite}")
    if failed:
        _failed_note(ax, failed)
    ax.set_ylabel("runs")
    ax.grid(True, alpha=0.3)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useMathText=True)
    _legend(ax, title=L.legend_title(group) if i == 0 else None)
    if not share or i == n - 1:
        ax.set_xlabel(L.axis_label(x), fontsize=9)
    g_sum = {"n": int(v.size), "label": glabel, "failed": failed, "non_finite": nonfinite}
    if v.size:
        g_sum.update(mean=_mean(v), std=_std(v), min=float(v.min()), max=float(v.max()), max_abs=float(np.abs(v).max()))
    else:
        g_sum.update(mean=math.nan, std=math.nan, min=math.nan, max=math.nan, max_abs=math.nan)
    return g_sum


# --- lines -----------------------------------------------------------------------------------


def lines(study, rows, fig, out_dir):
    """Mean of each y over the runs at each x, one line per group; the x of failed runs
    marked "x" on the top edge of every panel."""
    x, ys, group = fig["x"], fig.get("y", []), fig.get("group")
    ys = [ys] if isinstance(ys, str) else list(ys)
    f, axes = plt.subplots(
        len(ys), 1, figsize=(9.0, 1.2 + 2.3 * len(ys)), sharex=True, squeeze=False, layout="constrained"
    )
    _title(f, study, fig)
    xa = XAxis(x, [r.get(x) for r in rows])
    summary = {
        "kind": "lines",
        "x": x,
        "y": ys,
        "group": group,
        "file": fig["file"],
        "groups": {},
        "x_label": L.axis_label(x),
        "y_labels": [L.axis_label(y) for y in ys],
        "group_label": L.legend_title(group),
        "x_scale": xa.scale[0],
    }
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    allv = defaultdict(list)
    any_failed = any_unset = False
    for gi, (g, rs) in enumerate(L.grouped(rows, group).items()):
        gsum, failed, unset = _lines_group(axes, ys, rs, (xa, group, L.group(group, g)), colors[gi % len(colors)], allv)
        any_failed |= failed
        any_unset |= unset
        summary["groups"][L.fmt(g)] = gsum
    _lines_axes(axes, ys, xa, allv, any_failed, any_unset)
    _bottom_legend(f, axes[0, 0], title=L.legend_title(group))
    save_png(f, Path(out_dir) / fig["file"])
    return summary


def _lines_group(axes, ys, rs, keys, color, allv):
    """One group's runs ``rs`` in every panel (``keys``: the x axis, the group key, its label):
    ``(its summary, whether a run failed, whether a run has no value of a y)``."""
    xa, group, glabel = keys
    x = xa.key
    by_x = defaultdict(list)
    for r in _ok(rs):
        by_x[r.get(x)].append(r)
    xs = sorted((v for v in by_x if np.isfinite(xa(v))), key=xa)
    failed_x = sorted({r.get(x) for r in rs if r.get("status") != RowStatus.OK}, key=L.sort_key)
    fpos = [xa(v) for v in failed_x if np.isfinite(xa(v))]
    any_unset = False
    gsum = {
        "label": glabel,
        "failed": len([r for r in rs if r.get("status") != RowStatus.OK]),
        "failed_x": [L.fmt(v) for v in failed_x],
    }
    for ax, y in zip(axes[:, 0], ys):
        gsum[y] = _lines_panel(ax, y, (xa, xs, by_x), (color, glabel, group), fpos, allv)
        any_unset |= "no_value_x" in gsum[y]
    return gsum, bool(failed_x), any_unset


def _lines_axes(axes, ys, xa, allv, any_failed, any_unset):
    """The panels' scales, labels and grids (``allv``: each y's drawn means), and the note on
    the markers of failed runs and runs without a value."""
    for ax, y in zip(axes[:, 0], ys):
        _apply_scale(ax, "y", scale_for(allv[y]))
        ax.set_ylabel(textwrap.fill(L.axis_label(y), 34), fontsize=8.5)
        ax.grid(True, alpha=0.3)
        xa.apply(ax, label=ax is axes[-1, 0])
    if any_failed or any_unset:
        note = "; ".join(
            n
            for n, on in (
                ("x on the top edge: failed runs at that x", any_failed),
                ("^: runs without a value at that x", any_unset),
            )
            if on
        )
        axes[0, 0].text(0.0, 1.02, note, fontsize=7, transform=axes[0, 0].transAxes, va="bottom")


def _lines_panel(ax, y, points, style, fpos, allv):
    """One group's line of ``y`` in its panel ``ax`` (``points``: the x axis, the x values,
    the ok rows by x; ``style``: colour, label, group key), the failed runs' x ``fpos`` marked;
    the finite means are added to ``allv[y]``. Returns the line's summary."""
    xa, xs, by_x = points
    color, glabel, group = style
    means = []
    for v in xs:
        vals, _ = _finite([r.get(y) for r in by_x[v]])
        means.append(_mean(vals) if vals.size else math.nan)
    allv[y] += [m for m in means if np.isfinite(m)]
    ax.plot([xa(v) for v in xs], means, "o-", ms=3.5, color=color, label=glabel)
    _mark_failed(ax, fpos, color, _failed_label(group, glabel))
    # runs that ran but have no value of y (a settling time never reached by the end)
    unset = sorted({v for v in xs for r in by_x[v] if r.get(y) is None}, key=xa)
    if unset:
        tr = blended_transform_factory(ax.transData, ax.transAxes)
        what = "not settled by the end" if y.startswith("settling_time.") else f"no {y}"
        ax.plot(
            [xa(v) for v in unset],
            [1.0] * len(unset),
            transform=tr,
            color=color,
            ls="none",
            marker="^",
            ms=6,
            clip_on=False,
            label=f"{what}, {glabel}" if group else what,
        )
    fin = [m for m in means if np.isfinite(m)]
    if fin:
        out = {
            "min": min(fin),
            "max": max(fin),
            "spread": max(fin) - min(fin),
            "at_min_x": means[0],
            "at_max_x": means[-1],
        }
    else:
        out = {"min": math.nan, "max": math.nan, "spread": math.nan, "at_min_x": math.nan, "at_max_x": math.nan}
    if unset:
        out["no_value_x"] = [L.fmt(v) for v in unset]
    return out


# --- loglog ----------------------------------------------------------------------------------


def _stable(r):
    return r.get("status") == RowStatus.OK and bool(r.get("stable"))


# statistics in plain floats (correctly rounded sums): the same digits on every CPU, where
# numpy's reductions depend on the SIMD kernels the CPU gets
def _mean(values):
    return statistics.fmean(float(v) for v in values)


def _std(values):
    return statistics.pstdev([float(v) for v in values])


def _spread(values):
    """Relative spread std / mean."""
    return _std(values) / _mean(values)


def _slope(x, y):
    """The least-squares slope of y over x."""
    mx, my = _mean(x), _mean(y)
    return math.fsum((a - mx) * (b - my) for a, b in zip(x, y)) / math.fsum((a - mx) ** 2 for a in x)


def loglog(study, rows, fig, out_dir):
    x, y, group = fig["x"], fig["y"], fig.get("group")
    fit_below = fig.get("fit_below", math.inf)
    f, ax = plt.subplots(figsize=(9.0, 5.2), layout="constrained")
    _title(f, study, fig)
    summary = {
        "kind": "loglog",
        "x": x,
        "y": y,
        "group": group,
        "file": fig["file"],
        "groups": {},
        "x_label": L.axis_label(x),
        "y_label": L.axis_label(y),
        "group_label": L.legend_title(group),
    }
    ax.set_xscale("log")
    ax.set_yscale("log")
    drawn = False
    for g, rs in L.grouped(rows, group).items():
        summary["groups"][L.fmt(g)], drew = _loglog_group(ax, rs, (x, y, group), L.group(group, g), fit_below)
        drawn |= drew
    if not drawn:
        ax.set_ylim(1e-16, 1.0)
    if fit_below is not None and math.isfinite(L.as_float(fit_below)):
        ax.axvline(L.as_float(fit_below), color="0.5", lw=0.8, ls=":", label=f"order fitted below {L.fmt(fit_below)}")
    if any(v["failed"] for v in summary["groups"].values()):
        ax.text(0.0, 1.01, "x on the top edge: failed runs at that x", fontsize=7, transform=ax.transAxes, va="bottom")
    ax.set_xlabel(L.axis_label(x))
    ax.set_ylabel(L.axis_label(y))
    ax.grid(True, which="both", alpha=0.3)
    _bottom_legend(f, ax, title=L.legend_title(group))
    save_png(f, Path(out_dir) / fig["file"])
    return summary


def _loglog_group(ax, rs, keys, glabel, fit_below):
    """One group's runs ``rs`` on the loglog axes ``ax`` (``keys``: x, y, group): the stable
    ones as a line, the unstable ones as squares, the failed ones' x marked; the order fitted
    below ``fit_below``. Returns ``(its summary, whether anything was drawn)``."""
    x, y, group = keys
    drawn = False
    rs = sorted(rs, key=lambda r: L.sort_key(r.get(x)))
    good, unstable, failed = _loglog_sets(rs, x, y)
    (line,) = ax.plot([L.as_float(r[x]) for r in good], [L.as_float(r[y]) for r in good], "o-", ms=4, label=glabel)
    drawn |= bool(good)
    if unstable:
        ax.plot(
            [L.as_float(r[x]) for r in unstable],
            [L.as_float(r[y]) for r in unstable],
            "s",
            mfc="none",
            color=line.get_color(),
            ms=7,
            label=f"unstable runs, {glabel}",
        )
        drawn = True
    fx = [L.as_float(r.get(x)) for r in failed if L.as_float(r.get(x)) > 0 and np.isfinite(L.as_float(r.get(x)))]
    _mark_failed(ax, fx, line.get_color(), _failed_label(group, glabel))
    first_bad, last_good = _stability_edge(rs, x)
    return {
        "order": _fitted_order(good, x, y, fit_below),
        "fit_below": fit_below,
        "largest_stable": last_good,
        "first_unstable": first_bad,
        "errors": {str(r[x]): r.get(y) for r in good},
        "label": glabel,
        "failed": len(failed),
        "unstable": len(unstable),
        "failed_x": [L.fmt(r.get(x)) for r in failed],
    }, drawn


def _loglog_sets(rs, x, y):
    """``(stable, unstable, failed)`` runs of ``rs``: the stable and unstable ones with a
    positive x and a positive finite y."""
    good = [
        r
        for r in rs
        if _stable(r) and L.as_float(r.get(x)) > 0 and L.as_float(r.get(y)) > 0 and np.isfinite(L.as_float(r.get(y)))
    ]
    unstable = [
        r
        for r in rs
        if r.get("status") == RowStatus.OK
        and not r.get("stable")
        and L.as_float(r.get(x)) > 0
        and 0 < L.as_float(r.get(y)) < math.inf
    ]
    failed = [r for r in rs if r.get("status") != RowStatus.OK]
    return good, unstable, failed


def _fitted_order(good, x, y, fit_below):
    """The slope of log(mean y) over log x of the runs ``good`` with x up to ``fit_below``;
    ``None`` with fewer than two distinct x."""
    fit = defaultdict(list)
    for r in good:
        if L.as_float(r[x]) <= fit_below:
            fit[L.as_float(r[x])].append(L.as_float(r[y]))
    order = None
    if len(fit) >= 2:  # a slope needs two distinct x
        xs = sorted(fit)
        order = _slope([math.log(v) for v in xs], [math.log(_mean(fit[v])) for v in xs])
    return order


def _stability_edge(rs, x):
    """``(the x of the first run of rs that is not stable, the largest x of a stable run below
    it)``, each ``None`` when there is none; ``rs`` sorted by x."""
    first_bad = next((r.get(x) for r in rs if not _stable(r)), None)
    last_good = max(
        (
            r[x]
            for r in rs
            if _stable(r) and L.is_number(r.get(x)) and (first_bad is None or L.as_float(r[x]) < L.as_float(first_bad))
        ),
        default=None,
    )
    return first_bad, last_good


def draw(study, rows, fig, out_dir):
    return {"histogram": histogram, "lines": lines, "loglog": loglog}[fig["kind"]](study, rows, fig, out_dir)
