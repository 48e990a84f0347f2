"""The two guards are one core (build_scripts/cstr_cosim/fmu_build/guard/guard_core.c) behind thin
FMI 2.0 and FMI 3.0 entry points (fmi_guard.c, fmi3_guard.c), so what the core does is the same
on both FMU sets. Where the two copies of it had drifted apart before, each now the core's:

- a refusal in the error state names the error that led there, the second time too (the FMI 2.0
  copy kept each refusal as the reason, so the next one nested it: "...; the error was:
  fmi2DoStep is not allowed in state error; the error was: ...");
- fmiXSerializedFMUStateSize with a NULL size pointer says so (FMI 2.0 returned fmi2Error
  without a word);
- the state machine state a serialized state carries is one numbering for both (FMI 3.0 wrote
  Terminated as 8, FMI 2.0 as 16), so 8 is stepFailed, a state FMI 3.0 has not: refused there.

Measured with main's guards (369028c): every test here fails on one of the two versions (issue 28, item 3 (C))."""

import struct

import pytest

from support.guard_api import VERSIONS
from support.state_envelope import envelope, payload as payload_of

H = 0.01
TERMINATED, STEP, STEP_FAILED = 16, 4, 8  # the core's states (build_scripts/cstr_cosim/fmu_build/guard/guard_core.h)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def opened(request):
    api = VERSIONS[request.param]
    fmu = api.Fmu(request.getfixturevalue(api.fixture)["Reactor"])
    yield api, fmu
    fmu.close()


def in_error(api, fmu):
    """A Reactor whose exit from initialization failed (Da1 = 0 is a configuration error)."""
    i = fmu.instance()
    if api.number == 2:
        assert i.setup() == 0 and i.f.fmi2EnterInitializationMode(i.c) == 0, fmu.log[-3:]
        assert i.set(Da1=0.0) == 0, fmu.log[-3:]
        assert i.f.fmi2ExitInitializationMode(i.c) == 3, fmu.log[-3:]
    else:
        assert i.enter_init() == 0 and i.set(Da1=0.0) == 0, fmu.log[-3:]
        assert i.exit_init() == 3, fmu.log[-3:]
    return i


def test_every_refusal_in_the_error_state_names_the_first_error_once(opened):
    api, fmu = opened
    i = in_error(api, fmu)
    for _ in range(2):
        n = len(fmu.log)
        assert api.step(i, 0.0, H) == 3
        said = fmu.log[n][1]
        assert f"fmi{api.number}DoStep is not allowed in state" in said, said
        assert said.count("the error was: ") == 1 and "Da1 = 0.0" in said, said
    i.free()


def test_a_null_size_pointer_is_said(opened):
    api, fmu = opened
    i = api.stepping(fmu)
    status, state = i.get_state()
    assert status == 0, fmu.log[-3:]
    size = i.f.fmi2SerializedFMUstateSize if api.number == 2 else i.f.fmi3SerializedFMUStateSize
    n = len(fmu.log)
    assert size(i.c, state, None) == 3
    assert len(fmu.log) > n and "SerializedFMUStateSize: NULL size pointer".lower() in fmu.log[n][1].lower(), fmu.log[
        n:
    ]
    i.free()


def test_a_serialized_state_carries_the_state_in_one_numbering_for_both_versions(opened):
    api, fmu = opened
    i = api.stepping(fmu)
    data = i.serialize(i.get_state()[1])
    assert struct.unpack("<i", data[84:88])[0] == STEP
    assert (i.f.fmi2Terminate(i.c) if api.number == 2 else i.f.fmi3Terminate(i.c)) == 0, fmu.log[-3:]
    data = i.serialize(i.get_state()[1])
    assert struct.unpack("<i", data[84:88])[0] == TERMINATED
    status, _ = i.deserialize(envelope(data, payload_of(data), saved_state=STEP_FAILED))
    if api.number == 2:  # stepFailed: restored as step mode (a failed step is undone)
        assert status == 0, fmu.log[-3:]
    else:  # FMI 3.0 has no stepFailed
        assert status == 3 and "state machine state 8 is none in which" in fmu.log[-1][1], fmu.log[-3:]
    i.free()
