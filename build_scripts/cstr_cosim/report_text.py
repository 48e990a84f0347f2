"""The report's prose about a study: its section of ``artifacts/report.md`` (the study's
figures, the conclusions their numbers support, the failed runs by cause). The figures and
the numbers they summarize come from :mod:`.study_figures`."""

import re

import numpy as np

from . import labels as L
from .row_status import RowStatus

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def failure_key(message):
    """The cause of a failure: its message with the numbers (times, step sizes, values)
    replaced by ``#``, so that runs failing alike at different times group together."""
    return _NUMBER.sub("#", str(message or "")).strip()


def failure_causes(rows):
    """``[(count, first full message, statuses)]`` of the failed rows, grouped by
    :func:`failure_key`, in the order the causes first occur."""
    out = {}
    for r in rows:
        if r.get("status") == RowStatus.OK:
            continue
        msg = str(r.get("error") or "(no error message)")
        k = failure_key(msg)
        if k not in out:
            out[k] = [0, msg, []]
        out[k][0] += 1
        if r.get("status") not in out[k][2]:
            out[k][2].append(r.get("status"))
    return [tuple(v) for v in out.values()]


def ratio_sentence(what, a_label, a, b_label, b):
    """``"<what> is R times larger with <A> than with <B>"`` with the order chosen so that
    R >= 1 (or says that one or both are zero)."""
    if not (np.isfinite(a) and np.isfinite(b)):
        return None
    if a == b:
        return f"{what} is the same with {a_label} and with {b_label} ({a:.3g})."
    if min(a, b) <= 0:
        zero, other = (a_label, b_label) if a <= 0 else (b_label, a_label)
        return f"{what} is 0 with {zero} and {max(a, b):.3g} with {other}."
    (hi_l, hi), (lo_l, lo) = sorted([(a_label, a), (b_label, b)], key=lambda kv: -kv[1])
    return f"{what} is {hi / lo:.3g} times larger with {hi_l} than with {lo_l} ({hi:.3g} against {lo:.3g})."


def _failures(s, rows):
    """Failed runs per group of a figure, with the smallest x where they start."""
    out = []
    group, x = s.get("group"), s.get("x")
    for g, rs in L.grouped(rows, group).items():
        bad = [r for r in rs if r.get("status") != RowStatus.OK]
        if bad:
            nums = [L.as_float(r.get(x)) for r in bad if L.is_number(r.get(x))]
            where = ""
            if nums and x not in (None, "") and all(r.get(x) is not None for r in bad):
                where = f", from {L.name(x)} `{x}` = {L.fmt(min(nums))} on"
            out.append(
                f"{L.group(group, g)}: {len(bad)} of {len(rs)} runs failed{where} "
                f"(causes below; the error column of the table has each message)."
            )
    return out


def _n(v, fmt=".4g"):
    return "-" if v is None or not np.isfinite(v) else format(v, fmt)


def _conclusions(s, rows=()):
    out = _failures(s, rows) if s["kind"] != "loglog" else []
    if s["kind"] == "histogram":
        x = s["x"]
        for g, v in s["groups"].items():
            out.append(
                f"{v.get('label', g)}: {L.ref(x)} has mean {_n(v['mean'])} (std {_n(v['std'], '.3g')}), "
                f"range [{_n(v['min'])}, {_n(v['max'])}], largest |{x}| {_n(v['max_abs'], '.3g')} "
                f"over {v['n']} runs."
            )
        if len(s["groups"]) == 2:
            (g1, a), (g2, b) = s["groups"].items()
            sentence = ratio_sentence(
                f"The largest |{x}|", a.get("label", g1), a["max_abs"], b.get("label", g2), b["max_abs"]
            )
            if sentence:
                out.append(sentence)
    elif s["kind"] == "lines":
        x = s["x"]
        for y in s["y"]:
            spreads = {g: v[y]["spread"] for g, v in s["groups"].items() if np.isfinite(v[y]["spread"])}
            parts = ", ".join(
                f"{v.get('label', g)}: {_n(v[y]['min'])} .. {_n(v[y]['max'])} "
                f"(at the smallest / largest {L.quantity(x).symbol or x}: "
                f"{_n(v[y]['at_min_x'])} / {_n(v[y]['at_max_x'])})"
                for g, v in s["groups"].items()
            )
            text = f"{L.ref(y)} across {L.ref(x)}: {parts}"
            if spreads:
                most = max(spreads, key=spreads.get)
                text += (
                    f"; it depends most on {L.quantity(x).symbol or x} for "
                    f"{s['groups'][most].get('label', most)} (spread {spreads[most]:.3g})"
                )
            out.append(text + ".")
    else:
        x = s["x"]
        sym = L.quantity(x).symbol or x
        for g, v in s["groups"].items():
            order = "-" if v["order"] is None else f"{v['order']:.3f}"
            out.append(
                f"{v.get('label', g)}: fitted order {order} of {L.ref(s['y'])} in {L.ref(x)} "
                f"for {sym} <= {L.fmt(v['fit_below'])}; stable up to {sym} = {L.fmt(v['largest_stable'])}, "
                + (
                    f"unstable or failed from {sym} = {L.fmt(v['first_unstable'])} on."
                    if v["first_unstable"] is not None
                    else "stable over the whole range."
                )
            )
    return out


def section(study, rows, summaries):
    failed = [r for r in rows if r.get("status") != RowStatus.OK]
    lines = [
        f"### Study `{study.name}`",
        "",
        study.description,
        "",
        f"{len(rows)} runs ({len(failed)} failed), table `studies/{study.name}/results.csv`.",
        "",
    ]
    for s in summaries:
        lines += [f"![{study.name}](studies/{study.name}/{s['file']})", ""]
        lines += [f"- {c}" for c in _conclusions(s, rows)]
        lines.append("")
    if failed:
        lines += [
            "Failed runs by cause (count x the first run's error message; runs of one cause "
            "differ only in the numbers in it):",
            "",
        ]
        for n, msg, statuses in failure_causes(failed):
            kind = "" if statuses == [RowStatus.FAILED] else f" [{', '.join(str(s) for s in statuses)}]"
            lines.append(f"- {n} x {msg}{kind}")
        lines.append("")
    return "\n".join(lines) + "\n"
