"""Bad input to the public API, the SSP reader and the CSTR case files: one line naming the
argument (or file, or key) at fault and what would be valid, before any FMU is instantiated;
never an AttributeError, a run lost to an unwritable output file, or a NaN tolerance."""

import math
import os
import shutil
import zipfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cosim
from cosim import Component, Connection, System, SystemDescriptionError
from support.ssd_text import integrator, ssd

CASE = """[experiment]
stop_time = 0.1
step_size = 0.01

[controller]
k1 = -2.0
k2 = -3.0
"""


def tiny(fx):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 1.0}), Component("gain", fx["Gain"], {"k": 2.0})],
        [Connection("integrator.x", "gain.u")],
        stop_time=0.1,
        step_size=0.01,
    )


def one_line(exc):
    text = str(exc.value)
    assert "\n" not in text and text
    return text


# -- item 3: the type of every argument ---------------------------------------------------
def test_parameters_given_as_a_list_are_refused_naming_the_argument(fixture_fmus):
    for api in (cosim.simulate, cosim.Simulation):
        with pytest.raises(SystemDescriptionError) as exc:
            api(tiny(fixture_fmus), parameters=[("integrator.x0", 2.0)])
        text = one_line(exc)
        assert text.startswith("parameters: ") and "a mapping" in text and "list" in text


@pytest.mark.parametrize(
    "kw,words",
    [
        ({"record": "gain.y"}, ["record", "a list of"]),
        ({"record": [3]}, ["record", "not a variable name"]),
        ({"method": 3}, ["method", "gauss-seidel"]),
        ({"parameters": {"integrator.x0": [1.0]}}, ["parameters['integrator.x0']", "a number"]),
        ({"parameters": {1: 2.0}}, ["parameters", "not a variable name"]),
        ({"variable_step": "yes"}, ["variable_step", "True or False"]),
        ({"check_finite": None}, ["check_finite", "True or False"]),
        ({"progress": 5}, ["progress", "callable"]),
        ({"output_file": 5}, ["output_file", "str or pathlib.Path"]),
    ],
)
def test_wrong_types_are_refused_naming_the_argument(fixture_fmus, kw, words):
    with pytest.raises(SystemDescriptionError) as exc:
        cosim.simulate(tiny(fixture_fmus), **kw)
    text = one_line(exc)
    for w in words:
        assert w in text


def test_load_system_and_save_ssp_check_their_arguments(fixture_fmus, tmp_path):
    with pytest.raises(SystemDescriptionError, match="load_system path: 3 must be the path of a file"):
        cosim.load_system(3)
    with pytest.raises(SystemDescriptionError, match="save_ssp system: a str is not a cosim.System"):
        cosim.save_ssp("system.ssd", tmp_path / "x.ssp")
    with pytest.raises(SystemDescriptionError, match="save_ssp path"):
        cosim.save_ssp(tiny(fixture_fmus), None)
    with pytest.raises(SystemDescriptionError, match="system: ''"):
        cosim.simulate("")


@pytest.mark.parametrize(
    "make,words",
    [
        (
            lambda fx: Component("g", fx["Gain"], [("k", 2.0)]),
            "Component 'g' parameters: [('k', 2.0)] (a list) must be a mapping",
        ),
        (lambda fx: Component("g", None), "Component 'g' fmu: None must be the path of a file"),
        (lambda fx: Connection("a.y", 3), 'Connection end: 3 must be a "component.variable" name'),
        (lambda fx: System(Component("g", fx["Gain"])), "System components:"),
        (lambda fx: System([Component("g", fx["Gain"])], ["a.y -> b.u"]), "is not a cosim.Connection"),
    ],
)
def test_the_constructors_check_the_types_of_their_fields(fixture_fmus, make, words):
    with pytest.raises(SystemDescriptionError) as exc:
        make(fixture_fmus)
    assert words in one_line(exc)


# -- item 6: numeric options range-checked up front ------------------------------------------
@pytest.mark.parametrize(
    "kw,words",
    [
        ({"start_time": math.nan}, "start_time = nan is not a number"),
        ({"stop_time": math.inf}, "stop time inf must be finite"),
        ({"step_size": -0.01}, "step size -0.01 must be finite and > 0"),
        ({"step_size": math.nan}, "step_size = nan is not a number"),
    ],
)
def test_the_experiment_is_range_checked_before_the_run(fixture_fmus, kw, words):
    with pytest.raises(SystemDescriptionError) as exc:
        cosim.simulate(tiny(fixture_fmus), **kw)
    text = one_line(exc)
    assert text.startswith("experiment: ") and words in text


@pytest.mark.parametrize(
    "name,value,valid",
    [
        ("loop_tolerance", math.nan, "a finite number > 0"),
        ("loop_tolerance", 0.0, "a finite number > 0"),
        ("loop_tolerance", None, "a finite number > 0"),
        ("max_loop_iterations", -1, "an integer >= 1"),
        ("max_loop_iterations", 0, "an integer >= 1"),
        ("max_loop_iterations", 2.5, "an integer >= 1"),
        ("max_loop_iterations", True, "an integer >= 1"),
        ("max_memory", 0, "an integer >= 1"),
        ("max_memory", 1e9, "an integer >= 1"),
        ("start_time", "0", "must be a number"),
        ("stop_time", [1.0], "must be a number"),
        ("step_size", True, "must be a number"),
        ("output_interval", math.nan, "a finite number > 0"),
        ("rtol", math.nan, "a finite number > 0"),
        ("atol", -1.0, "a finite number > 0"),
        ("min_step", math.inf, "a finite number > 0"),
        ("max_step", 0.0, "a finite number > 0"),
    ],
)
def test_numeric_options_are_range_checked_before_the_run(fixture_fmus, name, value, valid):
    for api in (cosim.simulate, cosim.Simulation):
        with pytest.raises(SystemDescriptionError) as exc:
            api(tiny(fixture_fmus), **{name: value})
        text = one_line(exc)
        assert text.startswith(f"{name}: ") and valid in text


# -- item 4: output paths checked before the first step ---------------------------------------
@pytest.mark.parametrize(
    "where,words",
    [
        (lambda tmp: tmp, "is a folder"),
        (lambda tmp: tmp / "missing" / "out.csv", "does not exist"),
        (lambda tmp: tmp / "file.txt" / "out.csv", "is not a folder"),
    ],
)
def test_an_unwritable_output_file_is_refused_before_the_first_step(fixture_fmus, tmp_path, where, words):
    (tmp_path / "file.txt").write_text("x")
    calls = []
    out = where(tmp_path)
    with pytest.raises(SystemDescriptionError) as exc:
        cosim.simulate(tiny(fixture_fmus), output_file=out, progress=lambda t, t1: calls.append(t))
    text = one_line(exc)
    assert text.startswith(f"output_file {out}: ") and words in text
    assert calls == []  # no step was made
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in any folder")
def test_an_output_folder_without_write_permission_is_refused_up_front(fixture_fmus, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(SystemDescriptionError, match="cannot write in the folder"):
            cosim.simulate(tiny(fixture_fmus), output_file=ro / "out.csv")
    finally:
        ro.chmod(0o700)


def test_the_command_line_and_the_api_share_one_output_rule(tmp_path):
    from cosim.cli import check_output_file

    with pytest.raises(SystemDescriptionError, match=f"--output-file {tmp_path}: is a folder"):
        check_output_file(tmp_path)


# -- item 5: entity references in an .ssd or .ssv ----------------------------------------------
DOCTYPE = '<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE x [<!ENTITY ent "entity text">]>\n'


def test_an_entity_reference_in_an_ssd_is_a_description_error_naming_the_file(folder):
    text = ssd(integrator(), "").replace('<?xml version="1.0" encoding="UTF-8"?>\n', DOCTYPE)
    text = text.replace(
        "</ssd:System>",
        '</ssd:System><ssd:Annotations><ssc:Annotation type="x"><x>&ent;</x></ssc:Annotation></ssd:Annotations>',
        1,
    )
    (folder / "e.ssd").write_text(text)
    with pytest.raises(SystemDescriptionError) as exc:
        cosim.load_system(folder / "e.ssd")
    text = one_line(exc)
    assert text.startswith("e.ssd: ") and "&ent;" in text and "not supported" in text


def test_an_entity_reference_in_an_ssv_is_a_description_error_naming_the_file(folder):
    (folder / "p.ssv").write_text(
        DOCTYPE + '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="p">'
        '<ssv:Parameters><ssv:Parameter name="x0"><ssv:Real value="2"/></ssv:Parameter></ssv:Parameters>'
        '<ssc:Annotations><ssc:Annotation type="x"><x>&ent;</x></ssc:Annotation></ssc:Annotations>'
        "</ssv:ParameterSet>"
    )
    bind = '<ssd:ParameterBindings><ssd:ParameterBinding source="p.ssv"/></ssd:ParameterBindings>'
    (folder / "s.ssd").write_text(ssd(integrator(bind=bind), ""))
    with pytest.raises(SystemDescriptionError) as exc:
        cosim.load_system(folder / "s.ssd")
    text = one_line(exc)
    assert "s.ssd" in text and "p.ssv" in text and "&ent;" in text


def test_an_entity_reference_gives_exit_status_2_on_the_command_line(folder):
    import subprocess
    import sys

    text = ssd(integrator(), "").replace('<?xml version="1.0" encoding="UTF-8"?>\n', DOCTYPE)
    text = text.replace(
        "</ssd:System>",
        '</ssd:System><ssd:Annotations><ssc:Annotation type="x"><x>&ent;</x></ssc:Annotation></ssd:Annotations>',
        1,
    )
    (folder / "e.ssd").write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "cosim", "simulate", str(folder / "e.ssd")], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert "e.ssd" in proc.stderr and "unexpected" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# -- items 7 and 8: CSTR case files ------------------------------------------------------------
def test_a_folder_given_as_the_case_file_is_called_a_folder(tmp_path):
    from cstr_cosim.cases import CaseError, load_case

    with pytest.raises(CaseError) as exc:
        load_case(tmp_path)
    assert "is a folder" in one_line(exc) and "no such" not in str(exc.value)


def _case(tmp_path, extra):
    from cstr_cosim.cases import load_case

    (tmp_path / "c.toml").write_text(CASE + extra)
    return load_case(tmp_path / "c.toml")


@pytest.mark.slow
def test_the_sensor_seed_range_is_the_fmus_own(fmus, tmp_path):
    """The case file's check and the Sensor FMU take the seed's range from one constant; the
    check before the run reads it from the FMU's model description (any sensor FMU)."""
    from cstr_cosim.cases import CaseError
    from cstr_cosim.runner import check_case_fmus
    from fmpy import read_model_description

    md = read_model_description(str(Path(fmus["Sensor"])))
    seed = next(v for v in md.modelVariables if v.name == "seed")
    assert (int(seed.min), int(seed.max)) == (0, 2**31 - 1)
    with pytest.raises(CaseError) as exc:  # refused when the case file is read
        _case(tmp_path, "\n[sensor]\nnoise_std = 0.01\nseed = -1\n")
    text = one_line(exc)
    assert "c.toml: sensor.seed: -1 is outside the Sensor FMU's range" in text and "0 .. 2147483647" in text
    fmu_dir = Path(fmus["Reactor"]).parent
    case = _case(tmp_path, "\n[sensor]\nnoise_std = 0.01\nseed = 0\n")
    check_case_fmus(case, fmu_dir)
    case.sensor["seed"] = -1  # as if the case check were another's
    with pytest.raises(CaseError) as exc:
        check_case_fmus(case, fmu_dir)
    text = one_line(exc)
    assert "c.toml: sensor.seed: -1 is outside the range of sensor.seed in Sensor.fmu" in text
    assert "0 .. 2147483647" in text


def test_a_wrong_fmu_is_named_by_component_file_and_case_key(fmus, fixture_fmus, tmp_path):
    from cstr_cosim.cases import CaseError
    from cstr_cosim.runner import check_case_fmus

    shutil.copy(fixture_fmus["Gain"], tmp_path / "Gain.fmu")
    (tmp_path / "Broken.fmu").write_bytes(b"not a zip")
    shutil.copy(fmus["Reactor"], tmp_path / "Clash.fmu")  # issue 27 item 8: read within the archive rules
    with zipfile.ZipFile(tmp_path / "Clash.fmu", "a") as z:
        z.writestr("resources/a", b"1")
        z.writestr("resources/a/b", b"2")
    for name in ("Gain.fmu", "Broken.fmu", "Clash.fmu"):
        case = _case(tmp_path, f'\n[fmus]\nreactor = "{name}"\n')
        with pytest.raises(CaseError) as exc:
            check_case_fmus(case, Path(fmus["Reactor"]).parent)
        text = one_line(exc)
        assert "fmus.reactor" in text and "component 'reactor'" in text and name in text
    assert "'resources/a': is both a file and a folder" in text


# -- property: random wrong values for a handful of keywords -----------------------------------
NOT_A_NUMBER = st.one_of(
    st.text(max_size=5),
    st.booleans(),
    st.lists(st.floats(), max_size=2),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.complex_numbers(),
)
BAD = {
    "parameters": st.one_of(
        st.lists(st.tuples(st.text(max_size=5), st.floats()), max_size=2),
        st.integers(),
        st.text(max_size=5),
        st.dictionaries(st.integers(), st.floats(), min_size=1, max_size=2),
        st.dictionaries(
            st.just("integrator.x0"),
            st.one_of(st.none(), st.lists(st.floats(), max_size=2), st.complex_numbers()),
            min_size=1,
        ),
    ),
    "step_size": st.one_of(NOT_A_NUMBER, st.floats(max_value=0.0)),
    "stop_time": st.one_of(NOT_A_NUMBER, st.floats(max_value=0.0)),
    "loop_tolerance": st.one_of(NOT_A_NUMBER, st.none(), st.floats(max_value=0.0)),
    "max_loop_iterations": st.one_of(NOT_A_NUMBER, st.integers(max_value=0), st.floats()),
    "method": st.one_of(st.text(max_size=8).filter(lambda s: s not in cosim.master.METHODS), st.integers(), st.none()),
    "output_interval": st.one_of(NOT_A_NUMBER, st.floats(max_value=0.0), st.sampled_from([0.015, 0.003])),
    "record": st.one_of(
        st.text(max_size=5),
        st.integers(),
        st.lists(st.integers(), min_size=1, max_size=2),
        st.lists(st.text(min_size=1, max_size=5).filter(lambda s: "." not in s), min_size=1, max_size=2),
    ),
}


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_random_wrong_arguments_give_a_typed_one_line_error(fixture_fmus, tmp_path_factory, data):
    name = data.draw(st.sampled_from(sorted(BAD)))
    value = data.draw(BAD[name])
    out = tmp_path_factory.mktemp("property") / "out.csv"
    try:
        cosim.simulate(tiny(fixture_fmus), output_file=out, **{name: value})
    except (SystemDescriptionError, TypeError) as exc:
        text = str(exc)
        assert text and "\n" not in text, text
    else:
        pytest.fail(f"{name}={value!r} was accepted")
    assert list(out.parent.iterdir()) == [], "refused, yet a file was written"


def test_cstr_cosim_run_on_a_folder_exits_2_saying_it_is_a_folder(tmp_path):
    import subprocess
    import sys

    (tmp_path / "cases").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(tmp_path / "art"), "run", str(tmp_path / "cases")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "is a folder, not a case file" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "art").exists()  # refused before anything is built


# -- property: the command line, as a process: one line, exit 2, nothing left behind -------------
def _toml(value):
    if isinstance(value, str) and value.startswith("@"):
        return value[1:]  # a TOML literal (nan, inf, arrays, tables)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


WRONG_NUMBER = st.one_of(
    st.text(alphabet="abc xyz", max_size=4),
    st.booleans(),
    st.sampled_from(["@[1.0, 2.0]", "@{ a = 1 }", "@nan", "@[]"]),
)
WRONG_CASE_VALUES = {
    "experiment.stop_time": st.one_of(WRONG_NUMBER, st.floats(max_value=0.0, allow_nan=False), st.just("@inf")),
    "experiment.step_size": st.one_of(WRONG_NUMBER, st.floats(max_value=0.0, allow_nan=False), st.just("@-inf")),
    "experiment.method": st.one_of(st.sampled_from(["gauss", "Jacobi", ""]), st.integers(), st.floats()),
    "plant.Da1": st.one_of(WRONG_NUMBER, st.floats(max_value=0.0, allow_nan=False)),
    "plant.w0": st.one_of(
        WRONG_NUMBER.filter(lambda v: v != "@[1.0, 2.0]"), st.sampled_from(["@[1.0]", "@[nan, 0.0]"])
    ),
    "controller.law": st.one_of(st.sampled_from(["Exact", "pid", ""]), st.integers()),
    "controller.k1": st.one_of(WRONG_NUMBER, st.sampled_from(["@inf", "@-inf"])),
    "controller.u_max": st.one_of(st.text(alphabet="abc", min_size=1, max_size=3), st.just("@nan"), st.just("@[1.0]")),
    "reference.kind": st.one_of(st.sampled_from(["ramp", "Step"]), st.integers(min_value=3)),
    "reference.w2d": st.one_of(WRONG_NUMBER, st.sampled_from(["@inf", "@-inf"])),
    "sensor.seed": st.one_of(
        st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: v != int(v)),
        st.text(alphabet="12a", min_size=1, max_size=3),
        st.booleans(),
        st.integers(max_value=-1),
        st.integers(min_value=2**63, max_value=2**64),
    ),
}
WRONG_OPTIONS = st.one_of(
    st.tuples(st.just("--workers"), st.sampled_from(["-1", "x", "1.5", "nan", ""])),
    st.tuples(st.just("--connect-timeout"), st.sampled_from(["-1", "nan", "inf", "x", "0"])),
)


def _no_traceback_one_line(proc, what):
    assert proc.returncode == 2, (what, proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, (what, proc.stderr)


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_random_wrong_case_values_and_options_on_the_command_line(tmp_path_factory, data):
    import subprocess
    import sys
    from support.processes import wait_gone

    tmp = tmp_path_factory.mktemp("cli_property")
    art = tmp / "art"
    if data.draw(st.booleans(), label="a case file (else a sweep option)"):
        key = data.draw(st.sampled_from(sorted(WRONG_CASE_VALUES)), label="key")
        value = data.draw(WRONG_CASE_VALUES[key], label="value")
        table, name = key.split(".")
        base = {
            "experiment": {"stop_time": 0.1, "step_size": 0.01},
            "controller": {"k1": -2.0, "k2": -3.0},
            "sensor": {"noise_std": 0.01},
        }
        base.setdefault(table, {})[name] = value
        (tmp / "c.toml").write_text(
            "".join(f"[{t}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in kv.items()) for t, kv in base.items())
        )
        argv, what = ["run", str(tmp / "c.toml")], f"{key} = {_toml(value)}"
    else:
        option, value = data.draw(WRONG_OPTIONS, label="option")
        argv, what = ["sweep", f"{option}={value}", "step_size"], f"{option}={value}"
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(art), *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp,
    )
    _no_traceback_one_line(proc, what)
    assert not art.exists(), (what, "refused, yet something was written")
    assert wait_gone(str(art), 10.0) == [], what


# -- issue 27 item 8: a file that is not UTF-8, a column a CSV cannot name: exit 2, one line ----
REF2 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"


def _cosim(*args, cwd):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd
    )
    return proc.returncode, proc.stderr.strip()


def _one_line_2(code, err, *words):
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "unexpected" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def test_an_input_file_that_is_not_utf8_is_named(tmp_path):
    bad = tmp_path / "in.csv"
    bad.write_bytes(b'"time","Float64_continuous_input\xff"\n0,1\n1,2\n')
    with pytest.raises(SystemDescriptionError, match=r"input file .*in\.csv.*is not UTF-8 text \(byte 32"):
        cosim.simulate(REF2 / "Feedthrough.fmu", input=cosim.inputs.read_input_file(bad))
    code, err = _cosim("simulate", REF2 / "Feedthrough.fmu", "--input-file", bad, cwd=tmp_path)
    _one_line_2(code, err, "in.csv", "is not UTF-8 text")


@pytest.mark.slow
def test_system_files_that_are_not_utf8_are_named(folder, tmp_path):
    text = ssd(integrator(bind='<ssd:ParameterBindings><ssd:ParameterBinding source="p.ssv"/></ssd:ParameterBindings>'))
    (folder / "p.ssv").write_bytes(
        b'<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet '
        b'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        b'version="1.0" name="\xff"><ssv:Parameters/></ssv:ParameterSet>'
    )
    (folder / "s.ssd").write_text(text)
    code, err = _cosim("validate", folder / "s.ssd", cwd=folder)
    _one_line_2(code, err, "p.ssv", "Invalid bytes in character encoding")
    (folder / "b.ssd").write_bytes(text.replace('name="sys"', 'name="\xff"', 1).encode("latin-1"))
    code, err = _cosim("validate", folder / "b.ssd", cwd=folder)
    _one_line_2(code, err, "b.ssd", "Invalid bytes in character encoding")
    md_bad = tmp_path / "Md.fmu"
    with zipfile.ZipFile(REF2 / "Feedthrough.fmu") as src, zipfile.ZipFile(md_bad, "w") as z:
        for i in src.infolist():
            data = src.read(i)
            if i.filename == "modelDescription.xml":
                data = data.replace(b'description="', b'description="\xff', 1)
            z.writestr(i.filename, data)
    code, err = _cosim("validate", md_bad, cwd=tmp_path)
    _one_line_2(code, err, "Md.fmu", "is not a readable FMU", "Invalid bytes in character encoding")


@pytest.mark.parametrize("kind", ["case", "study"])
def test_case_and_study_files_that_are_not_utf8_are_named(tmp_path, kind):
    import subprocess
    import sys

    bad = tmp_path / f"{kind}.toml"
    bad.write_bytes(b"[experiment]\nstop_time = 0.1 # \xff\n")
    command = ["run", str(bad)] if kind == "case" else ["sweep", str(bad), "--workers", "0"]
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(tmp_path / "a"), *command],
        capture_output=True,
        text=True,
        timeout=300,
    )
    _one_line_2(proc.returncode, proc.stderr.strip(), f"{kind}.toml", "is not UTF-8 text")


@pytest.mark.parametrize("name, words", [("a,b", "a comma"), ('a"b', "a double quote"), ("a\nb", "a line break")])
def test_a_column_a_result_csv_cannot_name_is_refused_before_the_first_step(tmp_path, name, words):
    feed = REF2 / "Feedthrough.fmu"
    system = System([Component(name, feed)], stop_time=1.0, step_size=0.5)
    out = tmp_path / "r.csv"
    with pytest.raises(SystemDescriptionError, match=f"column .*Float64_continuous_output.*holds {words}") as exc:
        cosim.simulate(system, record=[f"{name}.Float64_continuous_output"], output_file=out)
    assert "\n" not in str(exc.value) and not out.exists() and not list(tmp_path.iterdir())
    res = cosim.simulate(system, record=[f"{name}.Float64_continuous_output"])  # no CSV: any name
    assert res.status == "complete"
    with pytest.raises(SystemDescriptionError, match="holds"):  # the one writer refuses too
        res.to_csv(out)
    assert not out.exists()


def test_the_result_csv_header_reads_back_in_fmpy_with_its_names(tmp_path):
    from fmpy.util import read_csv

    name = "f (x=1; 'y')"  # quotes, spaces, brackets: what a CSV can name
    system = System([Component(name, REF2 / "Feedthrough.fmu")], stop_time=1.0, step_size=0.5)
    out = tmp_path / "r.csv"
    res = cosim.simulate(system, record=[f"{name}.Float64_continuous_output"], output_file=out)
    back = read_csv(out)
    assert list(back.dtype.names) == res.columns == ["time", f"{name}.Float64_continuous_output"]
    from cosim.results import csv_header

    assert csv_header(['a"b', "c"]) == '"a""b","c"\n'  # RFC 4180 quoting


def test_an_ssp_component_a_csv_cannot_name_is_exit_2_on_the_command_line(tmp_path):
    ssp = tmp_path / "c.ssp"
    with zipfile.ZipFile(ssp, "w") as z:
        z.writestr(
            "SystemStructure.ssd",
            (
                '<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
                'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
                'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="s">'
                '<ssd:System name="s"><ssd:Elements><ssd:Component name="a,b" source="resources/F.fmu">'
                '<ssd:Connectors><ssd:Connector name="Float64_continuous_output" kind="output"><ssc:Real/>'
                "</ssd:Connector></ssd:Connectors></ssd:Component></ssd:Elements></ssd:System>"
                '<ssd:DefaultExperiment startTime="0" stopTime="1"/></ssd:SystemStructureDescription>'
            ),
        )
        z.write(REF2 / "Feedthrough.fmu", "resources/F.fmu")
    code, err = _cosim(
        "simulate",
        ssp,
        "--step-size",
        "0.5",
        "--record",
        "a,b.Float64_continuous_output",
        "--output-file",
        tmp_path / "r.csv",
        cwd=tmp_path,
    )
    _one_line_2(code, err, "column 'a,b.Float64_continuous_output'", "a comma", "--output-file")
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("name,value", [("rtol", 1e-6), ("atol", 1e-6), ("min_step", 1e-3), ("max_step", 0.1)])
def test_variable_step_settings_without_the_variable_step_mode_are_refused(fixture_fmus, name, value):
    """They would not be applied in a fixed-step run (they used to be checked and ignored)."""
    with pytest.raises(SystemDescriptionError, match=f"^{name}: is a setting of the variable-step mode"):
        cosim.simulate(tiny(fixture_fmus), **{name: value})
    res = cosim.simulate(tiny(fixture_fmus), variable_step=True, **{name: value})  # applied there
    assert res.status == "complete"


def test_the_command_line_refuses_variable_step_options_without_it(fixture_fmus, tmp_path):
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "cosim", "simulate", str(fixture_fmus["Integrator"]), "--rtol", "1e-6"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "--rtol: is a setting of the variable-step mode" in done.stderr and "--variable-step" in done.stderr
