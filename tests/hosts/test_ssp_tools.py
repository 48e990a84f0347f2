"""Our SSP and FMUs in libcosim (libcosimpy) and OMSimulator (its Python API).

Each host runs paper case 2 (build_scripts/cstr_cosim/case_files/case2.toml: k1 = -7, k2 = -8, w2d = 1, stop
time 10) from an SSP written by ``save_ssp`` through ``cstr_cosim.fmu_build.closed_loop``, in a
subprocess with that host's own venv python (tests/support/host_venvs.py; the scripts in tests/hosts/
import nothing of ours). Its trace is compared with our master's run of the same SSP by the
same exchange scheme: libcosim's fixed-step algorithm is Jacobi (every FMU steps from the
values of the last communication point), OMSimulator's ``oms_ma`` master is Gauss-Seidel
(outputs passed on in dependency order). Measured (max |host - ours| over w1, w2, u):
libcosim vs our jacobi run 3.3e-14 at h = 0.001 (and ~0.04 vs our gauss-seidel run),
OMSimulator vs our gauss-seidel run 3.6e-15 at h = 0.001 and at h = 0.1. Both hosts give
full doubles (libcosim's observer, OMSimulator's getValue); the differences come from the
hosts' time arithmetic (libcosim counts nanoseconds, OMSimulator adds h up: 1e-12 drift by
t = 10), so the bound is 1e-13. Neither host may log an error or a warning (issue 18 (1, 2))."""

import re
import subprocess
import zipfile
from pathlib import Path

import pytest
from lxml import etree

import cosim
from cosim.ssp import EXPERIMENT_NS, NS, OMS_NS, OSP_NS, load_system
from support.host_venvs import HostUnavailable, host_python
from support.ssp_tools import AGREEMENT, HOSTS, NAMES, case2_ssp, complaints, compare, host_env, read_rows, run_host


@pytest.mark.slow
@pytest.mark.parametrize("step_size", [1e-3, 0.1])
def test_libcosim_runs_our_ssp_as_our_jacobi_master_does(fmus, tmp_path, step_size):
    ssp = case2_ssp(fmus, tmp_path / "case2.ssp", step_size)
    out, log = run_host("libcosim", [HOSTS / "run_libcosim.py", ssp, 10.0, *NAMES], tmp_path)
    rows = read_rows(out)
    assert rows["time"][0] == step_size  # the step libcosim read from our annotation
    assert complaints(log) == []
    jacobi = compare(rows, ssp, "jacobi")
    assert max(jacobi.values()) < AGREEMENT, jacobi
    gauss_seidel = compare(rows, ssp, "gauss-seidel")
    assert max(gauss_seidel.values()) > 1e-4, gauss_seidel  # it is Jacobi, not Gauss-Seidel


@pytest.mark.slow
@pytest.mark.parametrize("step_size", [1e-3, 0.1])
def test_omsimulator_runs_our_ssp_as_our_gauss_seidel_master_does(fmus, tmp_path, step_size):
    """At h = 0.1 the Reactor's accuracy shows: OMSimulator passes its tolerance 1e-4 to
    fmi2SetupExperiment, and the Reactor keeps its tighter rtol (1e-10)."""
    ssp = case2_ssp(fmus, tmp_path / "case2.ssp", step_size)
    out, log = run_host(
        "omsimulator", [HOSTS / "run_omsimulator.py", ssp, 10.0, tmp_path / "oms.csv", *NAMES], tmp_path
    )
    assert f"fixed step: {step_size!r}" in out  # OMSimulator's API set the step from our SSP
    assert complaints(log) == []  # e.g. no "[getReal] getReal returned +/-inf"
    assert (tmp_path / "oms_res.csv").stat().st_size > 0  # its own result file: every variable
    rows = read_rows((tmp_path / "oms.csv").read_text())
    gauss_seidel = compare(rows, ssp, "gauss-seidel")
    assert max(gauss_seidel.values()) < AGREEMENT, gauss_seidel
    jacobi = compare(rows, ssp, "jacobi")
    assert max(jacobi.values()) > 1e-4, jacobi  # it is Gauss-Seidel, not Jacobi


def test_written_ssp_declares_namespaces_on_the_root_and_carries_every_step_annotation(fmus, tmp_path):
    ssp = case2_ssp(fmus, tmp_path / "c.ssp", 0.025)
    with zipfile.ZipFile(ssp) as z:
        text = z.read("SystemStructure.ssd").decode()
    root_tag = text[text.index("<ssd:SystemStructureDescription") :]
    root_tag = root_tag[: root_tag.index(">")]
    assert text.count("xmlns") == root_tag.count("xmlns")  # libcosim fails on any other
    root = etree.fromstring(text.encode())
    for el in root.iter():
        assert el.nsmap == root.nsmap
    ns = dict(NS, cc=EXPERIMENT_NS, osp=OSP_NS, oms=OMS_NS)
    de = "ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation"
    assert root.find(f"{de}[@type='org.cstr-cosim.experiment']/cc:Experiment", ns).get("stepSize") == "0.025"
    assert (
        root.find(f"{de}[@type='com.opensimulationplatform']/osp:Algorithm/osp:FixedStepAlgorithm", ns).get(
            "baseStepSize"
        )
        == "0.025"
    )
    # OMSimulator: the first annotation of the root system (OMSimulator 2 reads only that one)
    first = root.find("ssd:System/ssd:Annotations/ssc:Annotation", ns)
    assert first.get("type") == "org.openmodelica"
    info = first.find("oms:Annotations/oms:SimulationInformation", ns)
    assert (info.get("method"), info.get("fixedStepSize")) == ("oms_ma", "0.025")  # OMSimulator 3
    assert info.find("oms:FixedStepMaster", ns).get("stepSize") == "0.025"  # OMSimulator 2
    for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", ns):  # each runs on it
        ref = comp.find("ssd:Annotations/ssc:Annotation/oms:Annotations/oms:SimulationInformation", ns)
        assert ref.attrib == {"name": info.get("name")}


@pytest.mark.parametrize("keep", ["org.cstr-cosim.experiment", "com.opensimulationplatform", "org.openmodelica"])
def test_our_reader_takes_the_step_from_each_annotation_alone(fmus, tmp_path, keep, recwarn):
    """Reader and writer agree: each of the three annotations we write gives the step by
    itself; reading our own SSP warns about nothing."""
    ssp = case2_ssp(fmus, tmp_path / "c.ssp", 0.025)
    assert load_system(ssp).step_size == 0.025 and len(recwarn) == 0
    with zipfile.ZipFile(ssp) as z:
        root = etree.fromstring(z.read("SystemStructure.ssd"))
        entries = {n: z.read(n) for n in z.namelist()}
    for ann in list(root.iter(f"{{{NS['ssc']}}}Annotation")):
        parent = ann.getparent()
        is_solver = parent.getparent().tag == f"{{{NS['ssd']}}}System"
        if ann.get("type") != keep and (ann.get("type") != "org.openmodelica" or is_solver):
            parent.remove(ann)
        if len(parent) == 0:
            parent.getparent().remove(parent)
    entries["SystemStructure.ssd"] = etree.tostring(root)
    one = tmp_path / "one.ssp"
    with zipfile.ZipFile(one, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    system = load_system(one)
    assert system.step_size == 0.025 and system.warnings == []


HOSTS_PAGE = (Path(__file__).resolve().parents[2] / "docs" / "hosts.md").read_text()


def hosts_page_snippet(heading):
    """The code of the manual's section ``heading`` of docs/hosts.md, "In other tools" (its
    first indented block, from its first import on: the install line before it is shell)."""
    part = HOSTS_PAGE[HOSTS_PAGE.index(f"\n## {heading}\n") :]
    part = part[: part.find("\n## ", 4)] if "\n## " in part[4:] else part
    lines = [line[4:] for line in part.splitlines() if line.startswith("    ") or not line.strip()]
    text = "\n".join(lines)
    return text[re.search(r"^(from|import) \w", text, re.M).start() :].strip() + "\n"


@pytest.mark.slow
@pytest.mark.parametrize(
    "host,heading,method",
    [
        ("libcosim", "libcosim (libcosimpy)", "jacobi"),
        ("omsimulator", "OMSimulator (Python API, OMSimulator 3)", "gauss-seidel"),
    ],
)
def test_hosts_page_snippet_runs_as_printed(fmus, tmp_path, host, heading, method):
    """The snippet prints w2 at t = 10: our master's, by the host's exchange scheme."""
    ssp = case2_ssp(fmus, tmp_path / "case2.ssp", 1e-3)
    code = hosts_page_snippet(heading)
    out, _ = run_host(host, ["-c", code], tmp_path)
    # the printed line: a number, or a list of one (the host's logger may write after it, e.g.
    # the guard's warnings when the host frees its instances after Py_Finalize)
    values = [line for line in out.splitlines() if re.fullmatch(r"\[?\s*[-+0-9.e]+\s*\]?", line.strip())]
    assert values, out[-3000:]
    printed = float(values[-1].strip("[] "))
    ours = cosim.simulate(ssp, method=method, record=["reactor.w2"])
    assert abs(printed - ours["reactor.w2"][-1]) < AGREEMENT


def test_libcosim_refuses_our_fmi3_fmus_with_a_misleading_message(fmus3, tmp_path):
    """What docs/hosts.md says of libcosim and FMI 3.0: libcosimpy 0.0.6 cannot run FMI 3.0 FMUs
    and says only "Unable to create execution from path" (the path is right)."""
    ssp = case2_ssp(fmus3, tmp_path / "case2_fmi3.ssp", 0.001)
    try:
        python = host_python("libcosim")
    except HostUnavailable as exc:
        pytest.skip(f"libcosim is not available here: {exc}")
    done = subprocess.run(
        [str(python), str(HOSTS / "run_libcosim.py"), str(ssp), "1.0", *NAMES],
        cwd=tmp_path,
        env=host_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert ssp.is_file() and done.returncode != 0
    assert "Unable to create execution from path" in done.stderr, done.stderr[-3000:]
