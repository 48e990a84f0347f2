"""The figures of a case: states (paper Figs. 1, 3) and input (Figs. 2, 4), written atomically.

Each figure has the co-simulation with the continuous-time reference (dashed) and the
setpoints on top, and under it an error panel: |co-simulation - continuous reference| of
the first (main) run on a log scale. The title is wrapped to the figure width.
"""

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 110
TIME_LABEL = "time t (dimensionless)"
COLORS = {"w1": "tab:blue", "w2": "tab:orange", "u": "tab:green"}
VARIANT_COLORS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def save_png(fig, path):
    """Write ``fig`` as a PNG at ``path`` (atomically, without the matplotlib version in it) and
    close it; returns the path."""
    from cosim.files import replacing

    path = Path(path)
    try:
        with replacing(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI, metadata={"Software": None})
    finally:
        plt.close(fig)
    return path


def text_width(fig, text, fontsize, **kw):
    """Width in pixels of ``text`` (one line) as the figure's renderer draws it."""
    t = fig.text(0, 0, text, fontsize=fontsize, **kw)
    try:
        return t.get_window_extent(renderer=fig.canvas.get_renderer()).width
    finally:
        t.remove()


def wrap_title(fig, title, fontsize=10, margin=0.04, **kw):
    """``title`` wrapped (textwrap, on word boundaries) so that every line fits in the
    figure's width less ``margin`` on each side, measured with the renderer. A single word
    longer than the width is broken."""
    title = " ".join(str(title).split())
    limit = fig.get_figwidth() * fig.dpi * (1 - 2 * margin)
    width = max(10, int(limit / (0.5 * fontsize * fig.dpi / 72)))  # a first guess in characters
    while True:
        lines = textwrap.wrap(title, width=width, break_long_words=True) or [""]
        if width <= 10 or all(text_width(fig, line, fontsize, **kw) <= limit for line in lines):
            return "\n".join(lines)
        width -= 2


def set_title(fig, title, fontsize=10):
    return fig.suptitle(wrap_title(fig, title, fontsize), fontsize=fontsize)


def _arr(a):
    return np.asarray(a, dtype=float) if a is not None else None


def _on(times, ref_t, ref_v):
    """The reference ``ref_v`` on ``times`` (interpolated if the grids differ)."""
    ref_t, ref_v = _arr(ref_t), _arr(ref_v)
    if times.shape == ref_t.shape and np.array_equal(times, ref_t):
        return ref_v
    ok = np.isfinite(ref_t) & np.isfinite(ref_v)
    if ok.sum() < 2:
        return np.full(times.shape, np.nan)
    return np.interp(times, ref_t[ok], ref_v[ok], left=np.nan, right=np.nan)


def abs_error(run, reference, var):
    """``|run[var] - reference[var]|`` on the run's times with exact zeros and non-finite
    values masked (NaN), so that a log axis can draw it."""
    t = _arr(run["time"])
    with np.errstate(invalid="ignore", over="ignore"):
        e = np.abs(_arr(run[var]) - _on(t, reference["time"], reference[var]))
    return t, np.where(np.isfinite(e) & (e > 0), e, np.nan)


def _error_panel(ax, run, label, reference, variables):
    """|error| of ``run`` against ``reference`` for ``variables`` on a log y axis; guarded
    against all-zero or non-finite errors (nothing to draw: a note instead of a crash)."""
    ax.set_yscale("log")
    drawn = False
    notes = []
    for var in variables:
        if var not in run or reference is None or var not in reference or "time" not in reference:
            continue
        t, e = abs_error(run, reference, var)
        raw = _arr(run[var])
        if not np.all(np.isfinite(raw)):
            notes.append(f"{var}: non-finite values not drawn")
        if np.any(np.isfinite(e)):
            ax.plot(t, e, color=COLORS[var], lw=1.1, label=f"|{var} - {var} continuous|")
            drawn = True
        else:
            notes.append(f"{var}: no nonzero finite error")
    if not drawn:
        ax.set_ylim(1e-16, 1.0)
    if notes:
        ax.text(0.01, 0.04, "; ".join(notes), transform=ax.transAxes, fontsize=7, va="bottom")
    ax.set_ylabel("|error| (dimensionless)")
    ax.set_xlabel(TIME_LABEL)
    ax.grid(True, which="major", alpha=0.3)
    if drawn:
        _legend(ax)
    # y given: matplotlib then does not measure the axis under it to place the title (a third
    # of the time of drawing the figure); nothing of this panel is drawn above its top
    ax.set_title(
        textwrap.fill(f"co-simulation ({label}) minus continuous-time reference", 95), fontsize=8.5, y=1.0, pad=4.0
    )


def _legend(ax, **kw):
    """The legend right of the axes (it never covers a curve), long entries wrapped."""
    handles, texts = ax.get_legend_handles_labels()
    texts = [textwrap.fill(t, 34, subsequent_indent="  ") for t in texts]
    return ax.legend(
        handles,
        texts,
        fontsize=7.5,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        frameon=False,
        **kw,
    )


def _figure(height, ratios):
    fig, axes = plt.subplots(2, 1, figsize=(9.0, height), sharex=True, dpi=DPI, gridspec_kw={"height_ratios": ratios})
    return fig, axes


# margins of the case figures in pixels: at the bottom for the x tick labels and label, and
# around what is measured (y tick labels and label, title, legends, the error panel's title)
BOTTOM_PX, PAD_PX = 50, 8


def _tick_labels_width(fig, ax):
    """Width in pixels of the widest y tick label ``ax`` will draw (from its locator and
    formatter, without making the ticks)."""
    axis = ax.yaxis
    lo, hi = sorted(axis.get_view_interval())
    locs = [x for x in axis.get_majorticklocs() if lo <= x <= hi]
    labels = axis.get_major_formatter().format_ticks(locs)
    size = matplotlib.rcParams["ytick.labelsize"]
    return max((text_width(fig, t, size) for t in labels if t), default=0.0)


def _place(fig, axes, title):
    """The margins of a case figure from the sizes of what sits in them - the y tick labels
    and label on the left, the wrapped title on top, the legends on the right, the lower
    panel's title between the panels - measured with the renderer once. (matplotlib's
    constrained layout measures every tick label of the figure in two passes: half the time
    of drawing a case's figures.)"""
    renderer = fig.canvas.get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    ylabel = max(ax.yaxis.label.get_window_extent(renderer).width for ax in axes)
    ticks = max(_tick_labels_width(fig, ax) for ax in axes)
    left = ylabel + ticks + matplotlib.rcParams["ytick.major.size"] * fig.dpi / 72 + 3 * PAD_PX
    legends = [leg.get_window_extent(renderer).width for ax in axes if (leg := ax.get_legend())]
    right = max(legends, default=0.0) + 3 * PAD_PX
    title = title.get_window_extent(renderer).height
    gap = axes[1].title.get_window_extent(renderer).height + 2 * PAD_PX
    top, bottom = h - title - 2 * PAD_PX, BOTTOM_PX
    span = top - bottom
    fig.subplots_adjust(
        left=left / w, right=1 - right / w, top=top / h, bottom=bottom / h, hspace=2 * gap / max(span - gap, 1.0)
    )


def _run_style(i):
    return {"alpha": 1.0 if i == 0 else 0.7, "lw": 1.6 if i == 0 else 1.1, "ls": "-" if i == 0 else (0, (5, 1.5))}


def states_figure(path, title, runs, reference, extra=None):
    """``runs``: ``{label: {"time", "w1", "w2"}}`` (the first is the main run); ``reference``:
    continuous-time dict drawn dashed, with the setpoints ``"w1d"``, ``"w2d"`` if present;
    ``extra``: ``{label: dict}`` drawn dotted (e.g. the paper's law)."""
    fig, (ax, err) = _figure(6.6, (2.2, 1.0))
    heading = set_title(fig, title)
    for i, (label, r) in enumerate(runs.items()):
        for var in ("w1", "w2"):
            ax.plot(
                r["time"],
                r[var],
                color=COLORS[var],
                **_run_style(i),
                label=f"{var} ({label})" if len(runs) > 1 else var,
            )
    if reference is not None:
        for var in ("w1", "w2"):
            ax.plot(
                reference["time"],
                reference[var],
                "--",
                color="k",
                lw=0.9,
                label="continuous-time reference" if var == "w1" else None,
            )
        for j, var in enumerate(("w1d", "w2d")):
            if var in reference:
                ax.plot(
                    reference["time"],
                    reference[var],
                    color=COLORS[var[:2]],
                    lw=0.7,
                    ls="-.",
                    alpha=0.9,
                    label=f"setpoint {var}",
                )
    for label, r in (extra or {}).items():
        for var in ("w1", "w2"):
            ax.plot(r["time"], r[var], ":", color=COLORS[var], lw=1.4, label=f"{var} ({label})")
    ax.set_ylabel("states w1, w2 (dimensionless)")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    if runs:
        label, main = next(iter(runs.items()))
        _error_panel(err, main, label, reference, ("w1", "w2"))
    _place(fig, (ax, err), heading)
    return save_png(fig, path)


def input_figure(path, title, runs, reference, extra=None):
    fig, (ax, err) = _figure(5.6, (2.0, 1.0))
    heading = set_title(fig, title)
    for i, (label, r) in enumerate(runs.items()):
        ax.plot(
            r["time"],
            r["u"],
            color="tab:green" if i == 0 else VARIANT_COLORS[(i - 1) % 6],
            **_run_style(i),
            label=f"u ({label})" if len(runs) > 1 else "u",
        )
    if reference is not None:
        ax.plot(reference["time"], reference["u"], "--", color="k", lw=0.9, label="continuous-time reference")
    for label, r in (extra or {}).items():
        ax.plot(r["time"], r["u"], ":", color="tab:purple", lw=1.4, label=f"u ({label})")
    ax.set_ylabel("input u (dimensionless)")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    if runs:
        label, main = next(iter(runs.items()))
        _error_panel(err, main, label, reference, ("u",))
    _place(fig, (ax, err), heading)
    return save_png(fig, path)
