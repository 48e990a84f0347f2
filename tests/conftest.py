"""Shared fixtures: the project's FMUs, built once per test session with pythonfmu."""
import pytest

from build_scripts.build import build_all


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """``{name: path}`` of freshly built FMUs (Reactor, Controller, LinearController, Reference)."""
    return build_all(tmp_path_factory.mktemp("fmus"))
