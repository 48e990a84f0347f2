"""``artifacts/report.md``: every case's metrics, figures and the paper's claims beside what we
measured, then one section per study (when studies have been run)."""

import json
from pathlib import Path

from cosim.files import atomic_write_text

from .fmu_sets import FMU_SETS
from .text_files import read_text

ERRATA = (
    "**Errata.** The paper's printed control law is wrong in three ways that its two case "
    "studies hide: its f_v has w1d where w2d belongs (twice), drops Da2 and a factor 2 in the "
    "bracket (it prints `[1 + 2 v1 + w1d]` for `[1 + 2 Da2 (v1 + w2d)]`), and divides only one "
    "term by the input gain Da1 instead of the whole law. With Da1 = Da2 = 1 and w1d = 2 w2d "
    "(both case studies) the errors cancel exactly; anywhere else the printed law leaves a "
    "steady offset (case `general`). We implement the exact law "
    "`u = (-f_v + k1 v1 + k2 v2)/Da1`, "
    "`f_v = a[v1 + v2 + w2d + w2d' + Da2 (v1 + w2d)^2] - [1 + 2 Da2 (v1 + w2d)](v2 + w2d') - w2d''`. "
    "The paper's plant coefficient `a = 1 - Da1` is kept as the default; a mass balance gives "
    "`a = -(1 + Da1)` (case `mass_balance`)."
)


def _f(x, digits=4):
    if x is None:
        return "-"
    return f"{x:.{digits}g}"


def case_section(doc):
    m = doc["metrics"]
    name = doc["case"]
    lines = [
        f"### {name}",
        "",
        doc["description"],
        "",
        f"![{name} states](figures/{name}_states.png)",
        "",
        f"![{name} input](figures/{name}_input.png)",
        "",
    ]
    if doc.get("variants"):
        lines += [
            "| run | settling w2 | overshoot w2 % | final w2 | final u | IAE |",
            "| --- | --- | --- | --- | --- | --- |",
            f"| {doc.get('label', name)} | {_f(m['settling_time']['w2'])} | {_f(m['overshoot']['w2'])} | "
            f"{_f(m['final']['w2'], 6)} | {_f(m['final']['u'], 6)} | {_f(m['iae'])} |",
        ]
        for vname, v in doc["variants"].items():
            vm = v["metrics"]
            lines.append(
                f"| {v.get('label', vname)} | {_f(vm['settling_time']['w2'])} | {_f(vm['overshoot']['w2'])} | "
                f"{_f(vm['final']['w2'], 6)} | {_f(vm['final']['u'], 6)} | {_f(vm['iae'])} |"
            )
        lines.append("")
    if doc.get("paper_law_metrics"):
        pm = doc["paper_law_metrics"]
        lines += [
            f"The paper's printed law on the same plant settles at w2 = {_f(pm['final']['w2'], 6)} "
            f"(setpoint {doc['parameters'].get('controller.w2d', '-')}); the exact law at "
            f"{_f(m['final']['w2'], 6)}.",
            "",
        ]
    if doc.get("claims"):
        lines += ["| the paper says | measured | holds? |", "| --- | --- | --- |"]
        for c in doc["claims"]:
            lo, hi = c["expected"]
            rng = f"{_f(lo)} .. {_f(hi)}"
            lines.append(
                f"| {c['text']} | {c['metric']} = {_f(c['measured'], 5)} (claim: {rng}) | "
                f"{'yes' if c['holds'] else '**no**'} |"
            )
        lines.append("")
    return lines


def _is_shipped(doc):
    from .cases import list_cases

    source = doc.get("source")
    return source == "shipped" if source is not None else doc["case"] in list_cases()


def _case_table(docs):
    lines = [
        "| case | law | settling w1 | settling w2 | settling u | overshoot w1 % | overshoot w2 % "
        "| IAE | ISE | ITAE | peak abs u | final w2 | offset w2 | final u | max err vs continuous (w2) "
        "| max err vs sampled (w2) |",
        "| --- " * 16 + "|",
    ]
    for d in docs:
        m = d["metrics"]
        lines.append(
            f"| {d['case']} | {d['law']} | {_f(m['settling_time']['w1'])} | {_f(m['settling_time']['w2'])} "
            f"| {_f(m['settling_time']['u'])} | {_f(m['overshoot']['w1'])} | {_f(m['overshoot']['w2'])} "
            f"| {_f(m['iae'])} | {_f(m['ise'])} | {_f(m['itae'])} | {_f(m['peak_abs_u'])} "
            f"| {_f(m['final']['w2'], 6)} | {_f(m['offset']['w2'], 3)} | {_f(m['final']['u'], 4)} "
            f"| {_f(m['max_abs_error_continuous']['w2'], 3)} | {_f(m['max_abs_error_sampled']['w2'], 3)} |"
        )
    return lines


def _fmu_sets(docs):
    """Where the cases' FMUs came from, as each case's JSON says (``fmi_version``; a case run
    before that key existed ran on the FMI 2.0 set, the only one there was)."""
    versions = sorted({int(float(d.get("fmi_version", "2.0"))) for d in docs} or {2})
    return " and ".join(f"`artifacts/{FMU_SETS[v][0]}/` (FMI {v}.0)" for v in versions)


def write_report(artifacts):
    """(Re)write ``artifacts/report.md`` from the JSON files present; returns its path. The
    shipped cases come first; cases run from other files have their own section (with their
    file), so that an experiment run once is never mistaken for a shipped case."""
    artifacts = Path(artifacts)
    docs = _case_docs(artifacts)
    shipped = [d for d in docs if _is_shipped(d)]
    other = [d for d in docs if not _is_shipped(d)]
    lines = _head_lines(docs)
    lines += _case_table(shipped) if shipped else ["No shipped case has been run (`cstr-cosim run`)."]
    lines += _case_lines(shipped, other)
    lines += _studies_lines(artifacts)
    path = artifacts / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _case_docs(artifacts):
    """The cases' JSON documents in ``artifacts/results`` (by file name)."""
    docs = []
    for p in sorted((artifacts / "results").glob("*.json")):
        doc = json.loads(read_text(p))
        if "metrics" in doc and "case" in doc:
            docs.append(doc)
    return docs


def _head_lines(docs):
    """The report's title, its introduction (naming the FMU sets of ``docs``), the errata and the
    Cases heading."""
    return [
        "# CSTR exact feedback linearization: co-simulation report",
        "",
        "Generated by `cstr-cosim run` (and `cstr-cosim sweep` for the studies). All traces "
        f"are co-simulations of the FMUs in {_fmu_sets(docs)} with the `cosim` master "
        "(Gauss-Seidel, no delay on the controller's feedthrough). The model is the paper's "
        "dimensionless one: time t, the states w1, w2 and the input u have no units.",
        "",
        ERRATA,
        "",
        "## Cases",
        "",
    ]


def _case_lines(shipped, other):
    """After the cases' table: its legend, the shipped cases' sections, then the other cases'."""
    lines = [
        "",
        "Settling: counted from the setpoint's step (t = 0 for a constant setpoint, the "
        "step's or the transition's start), until the variable stays within 2 % of the step's "
        "height around its setpoint (w2d, the plant's steady w1 and u for it; for u 2 % of its "
        "peak deviation); '-': not settled by the end. Overshoot: beyond the setpoint, in % of "
        "the step. Offset: the last value minus the setpoint. IAE/ISE/ITAE of e2 = w2 - w2d "
        "from the step on. The error against the continuous-time loop "
        "is that of sampling at the communication step h (first order in h); against the "
        "sampled-data (ZOH) reference it is the co-simulation's own error.",
        "",
    ]
    for d in shipped:
        lines += case_section(d)
    if other:
        lines += [
            "## Other cases",
            "",
            "Case files run with `cstr-cosim run FILE`, not shipped with the package (remove "
            "`results/<case>.json` to drop one from this report):",
            "",
        ]
        lines += [f"- `{d['case']}`: `{d.get('source', '?')}`" for d in other] + [""]
        lines += _case_table(other) + [""]
        for d in other:
            lines += case_section(d)
    return lines


def _studies_lines(artifacts):
    """The Studies section: every study's section.md in ``artifacts/studies``; none: no lines."""
    lines = []
    studies_dir = artifacts / "studies"
    sections = sorted(studies_dir.glob("*/section.md")) if studies_dir.is_dir() else []
    if sections:
        lines += ["## Studies", ""]
        for s in sections:
            lines += [read_text(s).rstrip(), ""]
    return lines
