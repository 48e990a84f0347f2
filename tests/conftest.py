"""Shared fixtures: the project's FMUs, built once per test session with pythonfmu; the fixture
FMUs (tests/fixtures); the C hosts (tests/c_host, support/c_hosts.py). The tests are in folders by
subject (master, ssp, fmus, guard, app, hosts, project), their helpers in the package
``support`` (tests/ is on sys.path: pyproject's pytest ``pythonpath``)."""

import shutil
from pathlib import Path

import pytest

from cstr_cosim.fmu_build.build import FmuSpec, build_all, build_spec

pytest_plugins = ["support.c_hosts"]  # the fixtures fmu_host, c_host3, c_host3_me


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """``{name: path}`` of freshly built FMI 2.0 FMUs (Reactor, Controller, LinearController,
    Reference, Sensor)."""
    return build_all(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmus3(tmp_path_factory):
    """``{name: path}`` of the same FMUs built as FMI 3.0 (pythonfmu3)."""
    return build_all(tmp_path_factory.mktemp("fmus3"), fmi=3)


FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture(scope="session")
def fixture_fmus(tmp_path_factory):
    """Tiny FMUs with exact discrete-time answers: Integrator, Gain, Faulty, Types."""
    dest = tmp_path_factory.mktemp("fixture_fmus")
    out = {}
    for name in ("Integrator", "Gain", "Faulty", "Types"):
        lower = name.lower()
        spec = FmuSpec(
            name,
            f"cosim_fixture_{lower}_slave.py",
            f"cosim_fixture_{lower}_lib",
            source_dir=FIXTURES,
            equations=f"<p>test fixture {name}</p>",
        )
        out[name] = build_spec(spec, dest)
    return out


@pytest.fixture
def folder(fixture_fmus, tmp_path):
    """A folder with the Integrator, Gain and Types fixture FMUs, for SSDs beside them
    (support/ssd_text.py)."""
    for name in ("Integrator", "Gain", "Types"):
        shutil.copy(fixture_fmus[name], tmp_path / f"{name}.fmu")
    return tmp_path


C_STAIR = FIXTURES / "c_stair"
C_INTEGRATOR_ME = FIXTURES / "c_integrator_me"
C_EARLY_STEP = FIXTURES / "c_early_step"
C_CRASH = FIXTURES / "c_crash"


def build_c_fmu(source_dir, c_file, name, root, platform="linux64"):
    """A plain-C FMU (``name``.fmu in ``root``) of ``source_dir``'s modelDescription.xml and
    ``c_file``, built with the system C compiler (skips without one); ``platform``: the binaries
    folder (FMI 3.0: x86_64-linux)."""
    import subprocess
    import zipfile

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    so = root / f"{name}.so"
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o", str(so), str(source_dir / c_file)], check=True
    )
    fmu = root / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.write(source_dir / "modelDescription.xml", "modelDescription.xml")
        z.write(so, f"binaries/{platform}/{name}.so")
    return fmu


@pytest.fixture(scope="session")
def integrator_me_fmu(tmp_path_factory):
    """A plain-C FMI 2.0 FMU that offers only Model Exchange: x' = k u, y = x."""
    return build_c_fmu(C_INTEGRATOR_ME, "integrator_me.c", "IntegratorME", tmp_path_factory.mktemp("integrator_me"))


@pytest.fixture(scope="session")
def crash_fmu(tmp_path_factory):
    """A plain-C FMI 2.0 FMU that ends its process as its instance name says (WHERE_HOW: where
    instantiate, step or free; how segfault, abort, exit or hang); otherwise the Stair fixture."""
    return build_c_fmu(C_CRASH, "crash.c", "Crash", tmp_path_factory.mktemp("crash"))


@pytest.fixture(scope="session")
def early_step_fmu(tmp_path_factory):
    """A plain-C FMI 3.0 co-simulation FMU that returns early at t_event when allowed (y: 0, then 1)."""
    root = tmp_path_factory.mktemp("early_step")
    return build_c_fmu(C_EARLY_STEP, "early_step.c", "EarlyStep", root, platform="x86_64-linux")


@pytest.fixture(scope="session")
def stair_fmu(tmp_path_factory):
    """A plain-C FMU (no Python inside) that ends the simulation itself at t_end (fmi2Discard
    with fmi2Terminated), built with the system C compiler."""
    return build_c_fmu(C_STAIR, "stair.c", "Stair", tmp_path_factory.mktemp("stair"))
