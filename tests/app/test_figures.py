"""The case and study figures as a control engineer reads them: titles that fit, labelled
axes with units, error panels on log scales, failed runs marked, readable histograms and
report sections (small synthetic traces and rows; no co-simulation)."""

import math
import re
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from cstr_cosim import figures, labels as L, report_text as RT, study_figures as SF

LONG_TITLE = (
    "mismatch: Beyond the paper: plant Da1, Da2 20 % above the controller's model; integral "
    "action (k0 = -6, k = (-11, -6): poles -1, -2, -3) against none with the same two poles "
    "(k = (-2, -3): poles -1, -2) and a long tail to pass 200 characters"
)


@pytest.fixture
def captured(monkeypatch):
    """The figures drawn, kept open and not written (rendering is what takes the time; the
    tests that write PNGs do so without this fixture). Closed at the end of the test."""
    figs = []

    def save(fig, path):
        figs.append(fig)
        return path

    monkeypatch.setattr(figures, "save_png", save)
    monkeypatch.setattr(SF, "save_png", save)
    yield figs
    for f in figs:
        figures.plt.close(f)


def _traces(n=201, t_end=10.0):
    t = np.linspace(0.0, t_end, n)
    ref = {
        "time": t,
        "w1": 2 - 1.9 * np.exp(-t),
        "w2": 1 - 0.9 * np.exp(-t),
        "u": 6 * np.exp(-2 * t),
        "w1d": np.full(n, 2.0),
        "w2d": np.full(n, 1.0),
    }
    run = {
        "time": t,
        "w1": ref["w1"] + 1e-4 * np.sin(t),
        "w2": ref["w2"] + 1e-5 * t * np.exp(-t),
        "u": ref["u"] * (1 + 1e-3 * np.exp(-t)),
    }
    return run, ref


def _study(name="s"):
    return SimpleNamespace(name=name, description=f"{name}: a synthetic study")


def test_long_title_is_wrapped_to_the_figure_width_without_truncation(captured, tmp_path):
    run, ref = _traces()
    figures.states_figure(tmp_path / "s.png", LONG_TITLE, {"exact law": run}, ref)
    fig = captured[0]
    title = fig._suptitle.get_text()
    lines = title.split("\n")
    assert len(lines) >= 2
    assert " ".join(lines).split() == LONG_TITLE.split()  # every word, in order
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width = fig.get_figwidth() * fig.dpi
    for line in lines:
        assert figures.text_width(fig, line, fig._suptitle.get_fontsize()) <= width
    box = fig._suptitle.get_window_extent(renderer)
    assert box.x0 >= 0 and box.x1 <= width and box.y1 <= fig.get_figheight() * fig.dpi


def test_case_figures_have_units_setpoints_and_log_error_panels(captured, tmp_path):
    run, ref = _traces()
    variant = dict(run, w2=run["w2"] * 0.9)
    figures.states_figure(
        tmp_path / "s.png", "case", {"exact law": run, "no integral": variant}, ref, {"paper's printed law": run}
    )
    figures.input_figure(tmp_path / "u.png", "case", {"exact law": run}, ref)
    states, inp = captured
    top, err = states.axes[:2]
    assert "(dimensionless)" in top.get_ylabel() and "(dimensionless)" in err.get_ylabel()
    assert err.get_xlabel() == "time t (dimensionless)"
    assert err.get_yscale() == "log"
    assert [line.get_label() for line in top.lines if "setpoint" in line.get_label()] == [
        "setpoint w1d",
        "setpoint w2d",
    ]
    assert {line.get_label() for line in err.lines} >= {"|w1 - w1 continuous|", "|w2 - w2 continuous|"}
    assert err.get_title() == "co-simulation (exact law) minus continuous-time reference"
    assert any(line.get_linestyle() == "--" for line in top.lines)  # the dashed reference stays
    err_u = inp.axes[1]
    assert err_u.get_yscale() == "log" and len(err_u.lines) == 1
    # the error drawn is |run - reference| with the exact zero at t = 0 masked
    y = err.lines[0].get_ydata()
    assert np.isnan(y[0]) and np.allclose(y[1:], 1e-4 * np.abs(np.sin(run["time"][1:])))


def test_error_panel_survives_zero_nan_and_inf(tmp_path, monkeypatch):
    run, ref = _traces(51)
    same = dict(ref)  # error identically zero
    bad = dict(run)
    bad["w1"] = run["w1"].copy()
    bad["w1"][10:] = np.nan
    bad["w2"] = run["w2"].copy()
    bad["w2"][20] = np.inf
    bad["u"] = np.full_like(run["u"], np.nan)
    saved = []
    save = figures.save_png
    monkeypatch.setattr(
        figures,
        "save_png",
        lambda fig, path: saved.append((fig.axes[1].get_yscale(), fig.axes[1].get_ylim())) or save(fig, path),
    )
    figures.states_figure(tmp_path / "s0.png", "t", {"exact law": same}, ref)  # written for real
    figures.states_figure(tmp_path / "s1.png", "t", {"exact law": bad}, ref)
    figures.input_figure(tmp_path / "u1.png", "t", {"exact law": bad}, ref)
    assert [scale for scale, _ in saved] == ["log"] * 3
    lo, hi = saved[0][1]
    assert 0 < lo < hi and np.isfinite(hi)
    assert all((tmp_path / f).stat().st_size > 0 for f in ("s0.png", "s1.png", "u1.png"))
    t, e = figures.abs_error(bad, ref, "w2")
    assert np.isnan(e[20]) and np.isnan(e[0]) and np.all(e[np.isfinite(e)] > 0)


def _setpoint_rows():
    rows, i = [], 0
    for law in ("exact", "linear"):
        for w2d in np.linspace(0.25, 5.0, 20):
            r = {
                "run": i,
                "controller.law": law,
                "reference.w2d": float(w2d),
                "status": "ok",
                "error": "",
                "settling_time.w2": 4.6,
                "overshoot.w2": 0.0,
                "peak_abs_u": float(w2d) * 2,
                "stable": True,
            }
            if law == "linear" and w2d >= 2.5:
                t = 13.0 - w2d
                r = {
                    "run": i,
                    "controller.law": law,
                    "reference.w2d": float(w2d),
                    "status": "failed",
                    "stable": False,
                    "error": f"reactor: fmi2DoStep failed with status 2 (discard) at t = {t}: step size "
                    f"0.005; FMU log: [logStatusError] reactor: doStep(t = {t}, h = 0.005) "
                    f"discarded: state blew up at t = {t + 0.003}: (1e12, 1e6) (|w| > 1e+12)",
                }
            rows.append(r)
            i += 1
    return rows


SETPOINT_FIG = {
    "kind": "lines",
    "x": "reference.w2d",
    "y": ["settling_time.w2", "overshoot.w2", "peak_abs_u"],
    "group": "controller.law",
    "file": "setpoint.png",
    "title": "setpoint",
}


def test_lines_mark_runs_that_never_settled(captured, tmp_path):
    """Issue 21: a run that ran but never settled (settling time None) is a "^" on the top edge
    of its panel, not silently left out of the mean."""
    rows = _setpoint_rows()
    for r in rows:
        if r["controller.law"] == "exact" and r["reference.w2d"] > 4.0:
            r["settling_time.w2"] = None
    s = SF.draw(_study(), rows, SETPOINT_FIG, tmp_path)
    fig = captured[0]
    marks = [line for line in fig.axes[0].lines if line.get_marker() == "^"]
    assert len(marks) == 1 and marks[0].get_label().startswith("not settled by the end")
    assert sorted(marks[0].get_xdata()) == [
        r["reference.w2d"] for r in rows if r["controller.law"] == "exact" and r["reference.w2d"] > 4.0
    ]
    assert not [line for line in fig.axes[1].lines if line.get_marker() == "^"]  # overshoot has values
    assert s["groups"]["exact"]["settling_time.w2"]["no_value_x"] == ["4.25", "4.5", "4.75", "5"]


def test_lines_mark_failed_runs_and_use_readable_labels(captured, tmp_path):
    rows = _setpoint_rows()
    s = SF.draw(_study(), rows, SETPOINT_FIG, tmp_path)
    fig = captured[0]
    failed_x = sorted(r["reference.w2d"] for r in rows if r["status"] != "ok")
    assert len(failed_x) == 11
    for ax in fig.axes:
        marks = [line for line in ax.lines if line.get_gid() == "failed-runs"]
        assert len(marks) == 1 and marks[0].get_marker() == "x"
        assert sorted(marks[0].get_xdata()) == failed_x
        assert marks[0].get_label().startswith("failed runs")
    assert fig.axes[0].get_ylabel().replace("\n", " ") == "settling time of w2 from the step (dimensionless)"
    assert fig.axes[-1].get_xlabel() == "setpoint w2d (dimensionless)"
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "exact law (feedback linearization)" in texts and any(t.startswith("failed runs") for t in texts)
    assert not any("controller.law" in t for t in texts)
    # the summary keeps its keys (summary.json and other code read them)
    assert {"kind", "x", "y", "group", "file", "groups"} <= set(s)
    assert set(s["groups"]) == {"exact", "linear"} and s["groups"]["linear"]["failed"] == 11
    assert {"min", "max", "spread", "at_min_x", "at_max_x"} <= set(s["groups"]["exact"]["peak_abs_u"])


def test_axis_scale_is_chosen_from_the_data(captured, tmp_path):
    assert SF.scale_for([0.0, 0.001, 0.01, 0.05], spaced=True) == ("symlog", 0.001)
    assert SF.scale_for(list(np.linspace(0.25, 5, 20)), spaced=True)[0] == "linear"
    assert SF.scale_for([1.0, 2.0, 4.0], spaced=True)[0] == "linear"
    assert SF.scale_for([1e-3, 1e-2, 0.5])[0] == "log"
    assert SF.scale_for([0.0, 0.0, 5.0])[0] == "linear"
    rows = [
        {
            "run": i,
            "controller.u_max": u,
            "sensor.noise_std": s,
            "status": "ok",
            "error": "",
            "iae": 1.0 + s,
            "peak_abs_u": min(u, 6.0),
        }
        for i, (u, s) in enumerate((u, s) for u in (math.inf, 4.0, 1.0) for s in (0.0, 0.001, 0.01, 0.05))
    ]
    SF.draw(
        _study(),
        rows,
        {
            "kind": "lines",
            "x": "sensor.noise_std",
            "y": ["iae", "peak_abs_u"],
            "group": "controller.u_max",
            "file": "n.png",
        },
        tmp_path,
    )
    ax = captured[0].axes[-1]
    assert ax.get_xscale() == "symlog"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "0.001", "0.01", "0.05"]
    assert "u_max = none (unlimited)" in [t.get_text() for t in captured[0].legends[0].get_texts()]
    # infinity as an x value: drawn one step beyond the finite values, ticked by its label
    SF.draw(
        _study(),
        rows,
        {"kind": "lines", "x": "controller.u_max", "y": "iae", "group": "sensor.noise_std", "file": "u.png"},
        tmp_path,
    )
    ticks = [t.get_text() for t in captured[1].axes[0].get_xticklabels()]
    assert ticks[-1] == "none (unlimited)"


def _mismatch_rows(n=200):
    rng = np.random.default_rng(1)
    rows = []
    for i in range(n):
        rows.append(
            {
                "run": 2 * i,
                "controller.k0": 0.0,
                "status": "ok",
                "error": "",
                "offset_w2": float(rng.uniform(-0.13, 0.13)),
            }
        )
        rows.append(
            {
                "run": 2 * i + 1,
                "controller.k0": -6.0,
                "status": "ok",
                "error": "",
                "offset_w2": float(abs(rng.normal(0, 4e-12))),
            }
        )
    return rows


MISMATCH_FIG = {"kind": "histogram", "x": "offset_w2", "group": "controller.k0", "file": "h.png"}


def test_histogram_of_groups_with_very_different_spread_has_a_panel_each(captured, tmp_path):
    rows = _mismatch_rows()
    s = SF.draw(_study(), rows, MISMATCH_FIG, tmp_path)
    axes = captured[0].axes
    assert len(axes) == 2 and not s["shared_x"]
    widths = sorted(np.diff(ax.get_xlim())[0] for ax in axes)
    assert widths[1] / widths[0] > 1e6  # each panel has its own x range
    labels = [ax.get_legend().get_texts()[0].get_text() for ax in axes]
    assert labels == ["k0 = -6 (integral action)", "k0 = 0 (no integral action)"]
    assert all("(dimensionless)" in ax.get_xlabel() for ax in axes)
    for g in s["groups"].values():
        assert {"n", "mean", "std", "min", "max", "max_abs"} <= set(g) and g["n"] == 200
    section = RT.section(_study(), rows, [s])
    ratio = re.search(r"The largest \|offset_w2\| is (\S+) times larger with (.+?) than with (.+?) \(\d", section)
    assert ratio and float(ratio.group(1)) >= 1
    assert ratio.group(2) == "k0 = 0 (no integral action)" and ratio.group(3) == "k0 = -6 (integral action)"
    assert "`offset_w2`" in section


def test_histogram_with_failed_runs_and_nonfinite_values(captured, tmp_path):
    rows = _mismatch_rows(20)
    rows += [
        {"run": 100, "controller.k0": 0.0, "status": "failed", "error": "boom at t = 1.5"},
        {"run": 101, "controller.k0": -6.0, "status": "ok", "error": "", "offset_w2": math.nan},
        {"run": 102, "controller.k0": -6.0, "status": "ok", "error": "", "offset_w2": math.inf},
    ]
    s = SF.draw(_study(), rows, MISMATCH_FIG, tmp_path)
    marks = [line for ax in captured[0].axes for line in ax.lines if line.get_gid() == "failed-runs"]
    assert len(marks) == 1 and "failed runs: 1" in marks[0].get_label()
    assert s["groups"]["-6"]["non_finite"] == 2 and s["groups"]["0"]["failed"] == 1


def test_section_groups_failures_by_cause_with_the_full_message():
    rows = _setpoint_rows()
    s = {
        "kind": "lines",
        "x": "reference.w2d",
        "y": ["peak_abs_u"],
        "group": "controller.law",
        "file": "f.png",
        "groups": {},
    }
    text = RT.section(_study(), rows, [])
    first = next(r["error"] for r in rows if r["status"] != "ok")
    assert len(first) > 120
    causes = [line for line in text.splitlines() if re.match(r"- \d+ x ", line)]
    assert causes == [f"- 11 x {first}"]
    assert "Failed runs" in text
    assert RT.failure_key("at t = 12.855: step 0.005") == RT.failure_key("at t = 4.06: step 0.01")
    assert RT.failure_key("FMU not available") != RT.failure_key("state blew up")
    assert "linear law (Jacobian, pole placement): 11 of 20 runs failed" in "\n".join(RT._failures(s, rows))


@pytest.mark.parametrize("a,b", [(3.3e-11, 0.128), (0.128, 3.3e-11), (2.0, 2.0), (0.0, 1.0), (1.0, 0.0)])
def test_ratio_is_worded_with_a_factor_of_at_least_one(a, b):
    text = RT.ratio_sentence("The largest |x|", "A", a, "B", b)
    m = re.search(r"is (\S+) times larger with (\w) than with (\w)", text)
    if m:
        assert float(m.group(1)) >= 1
        assert (m.group(2), m.group(3)) == (("B", "A") if b > a else ("A", "B"))
    else:
        assert "the same" in text or "is 0 with" in text
    assert RT.ratio_sentence("x", "A", math.nan, "B", 1.0) is None


def test_labels_of_known_and_unknown_keys():
    assert L.axis_label("settling_time.w2") == "settling time of w2 from the step (dimensionless)"
    assert L.axis_label("experiment.step_size") == "communication step h (dimensionless)"
    assert L.name("sensor.noise_std") == "noise std of w1, w2 measurements"
    assert L.value("controller.u_max", math.inf) == "none (unlimited)"
    assert L.value("controller.k1", math.inf) == "∞"
    assert L.group("controller.k0", -6.0) == "k0 = -6 (integral action)"
    assert L.group("controller.k0", 0) == "k0 = 0 (no integral action)"
    assert L.ref("peak_abs_u") == "peak |u| (`peak_abs_u`)"
    for key in ("plant.some_new_thing", "weird_metric.w3", "nodots", "", "a.b.c", None, 42):
        text = L.axis_label(key)
        assert isinstance(text, str) and text and "_" not in text.replace("`", "")
        assert isinstance(L.group(key, [1, 2]), str) and isinstance(L.value(key, math.nan), str)
    assert L.name("plant.some_new_thing") == "plant some new thing"


@pytest.mark.slow
def test_unknown_columns_and_bad_values_do_not_crash(tmp_path):
    rows = [
        {
            "run": i,
            "plant.my_knob": k,
            "my_group": g,
            "status": st,
            "error": "x" if st != "ok" else "",
            "my_metric": v,
            "stable": st == "ok",
        }
        for i, (k, g, st, v) in enumerate(
            [
                (0.0, "a", "ok", 0.0),
                (1.0, "a", "ok", math.nan),
                (2.0, "a", "ok", math.inf),
                (3.0, "b", "failed", None),
                (0.0, "b", "ok", -1.0),
                (1.0, "b", "infrastructure", None),
                ("text", "b", "ok", 2.0),
            ]
        )
    ]
    study = _study()
    figs = [
        {
            "kind": "lines",
            "x": "plant.my_knob",
            "y": ["my_metric", "missing_column"],
            "group": "my_group",
            "file": "l.png",
        },
        {"kind": "histogram", "x": "my_metric", "group": "my_group", "file": "h.png"},
        {"kind": "histogram", "x": "missing_column", "file": "h2.png"},
        {"kind": "loglog", "x": "plant.my_knob", "y": "my_metric", "group": "my_group", "file": "g.png"},
    ]
    sums = [SF.draw(study, rows, f, tmp_path) for f in figs]
    text = RT.section(study, rows, sums)
    assert sums[0]["x_label"] == "plant my knob" and "my metric" in sums[0]["y_labels"][0]
    assert "- 2 x x [failed, infrastructure]" in text
    assert all((tmp_path / f["file"]).stat().st_size > 0 for f in figs)


def test_loglog_marks_failed_and_unstable_runs(captured, tmp_path):
    rows = []
    for i, h in enumerate((0.001, 0.01, 0.1, 0.2, 0.4, 0.5)):
        r = {
            "run": i,
            "experiment.method": "jacobi",
            "experiment.step_size": h,
            "status": "ok",
            "error": "",
            "max_abs_error_continuous.w2": 0.3 * h,
            "stable": h < 0.3,
        }
        if h == 0.5:
            r = {
                "run": i,
                "experiment.method": "jacobi",
                "experiment.step_size": h,
                "status": "failed",
                "error": "blew up at t = 5.5",
                "stable": False,
            }
        rows.append(r)
    s = SF.draw(
        _study(),
        rows,
        {
            "kind": "loglog",
            "x": "experiment.step_size",
            "y": "max_abs_error_continuous.w2",
            "group": "experiment.method",
            "fit_below": 0.05,
            "file": "l.png",
        },
        tmp_path,
    )
    ax = captured[0].axes[0]
    marks = [line for line in ax.lines if line.get_gid() == "failed-runs"]
    assert len(marks) == 1 and list(marks[0].get_xdata()) == [0.5]
    assert ax.get_xscale() == ax.get_yscale() == "log"
    g = s["groups"]["jacobi"]
    assert abs(g["order"] - 1) < 1e-9 and g["largest_stable"] == 0.2 and g["first_unstable"] == 0.4
    assert ax.get_xlabel() == "communication step h (dimensionless)"


def test_output_is_deterministic(tmp_path):
    rows = _setpoint_rows()
    out = []
    for d in ("a", "b"):
        s = SF.draw(_study(), rows, SETPOINT_FIG, tmp_path / d)
        out.append([(tmp_path / d / "setpoint.png").read_bytes(), RT.section(_study(), rows, [s])])
    assert out[0] == out[1]
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]


def test_the_report_prose_needs_no_figures():
    """Issue 28, item 4: study_figures only draws; the report's prose about a study
    (report_text) writes its section without matplotlib, and study_figures has none of it."""
    code = (
        "import sys, cstr_cosim.report_text as RT; "
        "assert 'matplotlib' not in sys.modules, sorted(m for m in sys.modules if 'matplotlib' in m)[:3]; "
        "import cstr_cosim.study_figures as SF; "
        "assert not [n for n in ('section', 'failure_key', 'failure_causes', 'ratio_sentence') if hasattr(SF, n)]"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
