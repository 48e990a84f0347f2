"""Shared fixtures: the project's FMUs, built once per test session with pythonfmu."""
import pytest

from pathlib import Path

from cstr_cosim.fmu_build.build import FmuSpec, build_all, build_spec


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """``{name: path}`` of freshly built FMUs (Reactor, Controller, LinearController, Reference)."""
    return build_all(tmp_path_factory.mktemp("fmus"))


FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture(scope="session")
def fixture_fmus(tmp_path_factory):
    """Tiny FMUs with exact discrete-time answers: Integrator, Gain, Faulty, Types."""
    dest = tmp_path_factory.mktemp("fixture_fmus")
    out = {}
    for name in ("Integrator", "Gain", "Faulty", "Types"):
        lower = name.lower()
        spec = FmuSpec(name, f"cosim_fixture_{lower}_slave.py", f"cosim_fixture_{lower}_lib",
                       source_dir=FIXTURES, equations=f"<p>test fixture {name}</p>")
        out[name] = build_spec(spec, dest)
    return out
