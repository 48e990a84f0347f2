"""FMU states on both FMU sets (FMI 2.0 and 3.0, through the guards' raw hosts of
tests/support/guard_api.py):

1. an FMU state is the whole state: saved in A (non-default parameters, a host tolerance, some
   steps), set into B (a default instance after initialization, or one right after
   instantiation: FMI 3.0.2 2.2.6.4 "restart from a stored state"), B continues bit for bit as
   A does, in memory (get/set) and serialized (serialize/deserialize), for every FMU;
2. a crafted state (edited bytes, the CRC-32 recomputed) with a value refused on every other
   path is refused: fmiXError, the reason in the host's log, and the instance continues bit for
   bit as an untouched twin (issue 27, items 1 and 2)."""

import json
import math
import struct

import pytest

from support.guard_api import VERSIONS
from support.state_envelope import envelope, payload as payload_of

H = 0.01
BEFORE, AFTER = 5, 8  # steps of A before the state is taken, and after

# per FMU: non-default parameters (set before initialization), inputs, the outputs compared
CASES = {
    "Reactor": (
        {"Da1": 2.0, "Da2": 0.5, "model_form": 1, "w1_0": 0.3, "w2_0": 0.2, "rtol": 1e-8},
        {"u": 0.7},
        ("w1", "w2"),
    ),
    "Controller": (
        {
            "Da1": 2.0,
            "Da2": 0.5,
            "model_form": 1,
            "k1": -4.0,
            "k2": -5.0,
            "k0": -1.0,
            "z_0": 0.3,
            "limit_u": 1,
            "u_min": -5.0,
            "u_max": 5.0,
        },
        {"w1": 0.4, "w2": 0.3, "w2d": 1.0, "w2d_der": 0.1, "w2d_der2": -0.2},
        ("u", "e2", "v2", "z"),
    ),
    "LinearController": (
        {"Da1": 2.0, "Da2": 0.5, "k1": -4.0, "k2": -5.0, "k0": -1.0, "z_0": 0.3},
        {"w1": 0.4, "w2": 0.3, "w2d": 1.0},
        ("u", "e2", "z"),
    ),
    "Reference": (
        {"kind": 2, "w2d_start": 0.5, "w2d_end": 1.5, "t_start": 0.02, "duration": 0.05},
        {},
        ("w2d", "w2d_der", "w2d_der2"),
    ),
    "Sensor": ({"noise_std": 0.1, "seed": 42}, {"w1": 0.4, "w2": 0.3}, ("w1_meas", "w2_meas")),
}
TOLERANCE = 1e-12  # the host's (tighter than the Reactor's rtol = 1e-8 above: it wins)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def opened(request):
    api = VERSIONS[request.param]
    fmus = request.getfixturevalue(api.fixture)
    fmu = {name: api.Fmu(fmus[name]) for name in CASES}
    yield api, fmu
    for f in fmu.values():
        f.close()


def initialized(api, fmu, parameters=None, tolerance=None):
    """An instance after initialization, with ``parameters`` set before it (and the host's
    tolerance given)."""
    i = fmu.instance()
    if api.number == 2:
        assert i.f.fmi2SetupExperiment(i.c, tolerance is not None, tolerance or 0.0, 0.0, 0, 0.0) == 0, fmu.log[-3:]
        assert i.set(**(parameters or {})) == 0, fmu.log[-3:]
        assert i.f.fmi2EnterInitializationMode(i.c) == 0, fmu.log[-3:]
    else:
        assert i.set(**(parameters or {})) == 0, fmu.log[-3:]
        assert i.enter_init(tolerance=tolerance) == 0, fmu.log[-3:]
    assert (i.f.fmi2ExitInitializationMode(i.c) if api.number == 2 else i.exit_init()) == 0, fmu.log[-3:]
    return i


def run(api, fmu, i, outputs, start, steps):
    """The outputs after each of ``steps`` steps from step number ``start`` (their bits)."""
    rows = []
    for k in range(start, start + steps):
        assert api.step(i, k * H, H) == 0, fmu.log[-3:]
        rows.append([struct.pack("<d", x) for x in api.reals(i, *outputs)])
    return rows


def take(api, fmu, case):
    """A's state (in memory and serialized) after BEFORE steps, and A's outputs at that point
    and over the AFTER steps that follow."""
    parameters, inputs, outputs = case
    a = initialized(api, fmu, parameters, TOLERANCE)
    assert a.set(**inputs) == 0
    run(api, fmu, a, outputs, 0, BEFORE)
    _, state = a.get_state()
    data = a.serialize(state)
    now = [struct.pack("<d", x) for x in api.reals(a, *outputs)]
    return state, data, now, run(api, fmu, a, outputs, BEFORE, AFTER)


@pytest.fixture(scope="module")
def saved(opened):
    """Per FMU: :func:`take`."""
    api, fmu = opened
    return {name: take(api, fmu[name], case) for name, case in CASES.items()}


def into(api, fmu, where):
    """B, the instance the state goes into: default, after initialization and a step, or
    right after instantiation."""
    if where == "instantiated":
        return fmu.instance("b")
    b = initialized(api, fmu)
    assert api.step(b, 0.0, H) == 0
    return b


def restore_and_continue(api, fmu, taken, outputs, where, path):
    state, data, now, expected = taken
    b = into(api, fmu, where)
    if path == "serialized":
        status, state = b.deserialize(data)
        assert status == 0, fmu.log[-3:]
    assert api.set_state(b, state) == 0, fmu.log[-3:]
    assert [struct.pack("<d", x) for x in api.reals(b, *outputs)] == now
    assert run(api, fmu, b, outputs, BEFORE, AFTER) == expected, fmu.log[-3:]
    if path == "serialized":
        api.free_state(b, state)
    b.free()


@pytest.mark.parametrize("path", ["in memory", "serialized"])
@pytest.mark.parametrize("where", ["initialized", "instantiated"])
@pytest.mark.parametrize("name", CASES)
def test_a_restored_state_continues_bit_for_bit(opened, saved, name, where, path):
    api, fmu = opened
    restore_and_continue(api, fmu[name], saved[name], CASES[name][2], where, path)


@pytest.fixture(scope="module")
def mix(tmp_path_factory):
    """The bench's Mix.fmu (FMI 2.0 only), opened in the raw FMI 2.0 host."""
    from cstr_cosim.fmu_build.build import BENCH_FMUS, build_spec

    fmu = VERSIONS[2].Fmu(build_spec(BENCH_FMUS["Mix"], tmp_path_factory.mktemp("mix")))
    yield fmu
    fmu.close()


@pytest.mark.parametrize("path", ["in memory", "serialized"])
@pytest.mark.parametrize("where", ["initialized", "instantiated"])
def test_a_restored_mix_state_continues_bit_for_bit(mix, where, path):
    api, case = VERSIONS[2], ({"a": 2.0, "b": -1.5}, {"u1": 0.3, "u2": 0.5}, ("y",))
    restore_and_continue(api, mix, take(api, mix, case), case[2], where, path)


# -- crafted states ------------------------------------------------------------------------------
# per FMU: (a value refused on every other path, the words the log says)
CRAFTED = {
    "Reactor": [
        ({"Da1": -1.0}, "Da1"),
        ({"Da1": math.inf}, "Da1"),
        ({"Da1": math.nan}, "Da1"),
        ({"model_form": 7}, "model_form = 7 is outside [0, 1]"),
        ({"rtol": 5.0}, "rtol = 5.0"),
        ({"Da2": -0.5}, "Da2"),
        ({"w1_0": math.inf}, "w1_0"),
        ({"w1": math.nan}, "w1"),
        ({"w2": math.inf}, "w2"),
        ({"_h_next": -1.0}, "_h_next"),
        ({"_tolerance": 2.0}, "_tolerance"),
        ({"Da1": "2"}, "Da1 = '2' is a str"),
        ({"model_form": 0.5}, "model_form = 0.5 is a float"),
        ({"model_form": True}, "model_form = True is a bool"),
        ({"_initialized": 1}, "_initialized"),
        ({"Da1": 10**400}, "Da1"),
        ({"_h_next": None}, "_h_next"),
    ],
    "Controller": [
        ({"k1": 1.0}, "Hurwitz"),
        ({"k0": -30.0}, "Hurwitz"),
        ({"k2": math.inf}, "k2"),
        ({"Da1": 0.0}, "Da1"),
        ({"u_min": math.nan}, "u_min"),
        ({"u_min": 6.0}, "u_min"),
        ({"z": math.inf}, "z = inf"),
        ({"z_0": math.nan}, "z_0"),
        ({"model_form": 2}, "model_form = 2"),
        ({"k1": [1]}, "k1 = [1] is a list"),
        ({"limit_u": 2}, "limit_u"),
    ],
    "LinearController": [({"k2": 0.5}, "Hurwitz"), ({"Da2": -1.0}, "Da2")],
    "Reference": [
        ({"kind": 3}, "kind = 3 is outside [0, 2]"),
        ({"duration": 0.0}, "duration"),
        ({"duration": -1.0}, "duration = -1.0 is outside"),
        ({"w2d_end": math.inf}, "w2d_end"),
        ({"time": math.nan}, "time"),
    ],
    "Sensor": [
        ({"noise_std": -1.0}, "noise_std"),
        ({"noise_std": math.inf}, "noise_std"),
        ({"seed": -1}, "seed = -1 is outside"),
        ({"_rng_state": 5}, "_rng_state"),
        ({"_rng_state": [3, [1] * 10, None]}, "rng_state"),
        ({"_rng_state": [3, [1] * 625, "x"]}, "rng_state"),
    ],
}


def crafted_cases():
    return [
        pytest.param(name, changes, words, id=f"{name}-{json.dumps(changes)[:40]}")
        for name, cases in CRAFTED.items()
        for changes, words in cases
    ]


@pytest.mark.slow
@pytest.mark.parametrize("name, changes, words", crafted_cases())
def test_a_crafted_state_is_refused_and_changes_nothing(opened, saved, name, changes, words):
    api, fmu = opened
    f = fmu[name]
    state, data, _, expected = saved[name]
    outputs = CASES[name][2]
    payload = json.loads(payload_of(data))
    for key in changes:
        assert key in payload or (key == "time" and api.number == 3), (key, sorted(payload))
    crafted = envelope(data, json.dumps(dict(payload, **changes)).encode())
    x, twin = (into(api, f, "initialized") for _ in range(2))
    for i in (x, twin):
        assert api.set_state(i, state) == 0, f.log[-3:]
    status, bad = x.deserialize(crafted)
    assert status == 0, f.log[-3:]  # intact bytes: the model judges the values
    n = len(f.log)
    assert api.set_state(x, bad) == 3
    refusal = [m for s, m in f.log[n:] if s == 3]
    assert refusal and "setFMUstate refused" in refusal[0] and words in refusal[0], f.log[n:]
    assert run(api, f, x, outputs, BEFORE, AFTER) == run(api, f, twin, outputs, BEFORE, AFTER) == expected
    api.free_state(x, bad)
    x.free()
    twin.free()


def test_a_refused_state_leaves_a_fresh_instance_as_it_was(opened, saved):
    """Refused right after instantiation, the instance is still instantiated: it initializes
    and runs as any other."""
    api, fmu = opened
    f = fmu["Reactor"]
    _, data, _, _ = saved["Reactor"]
    payload = dict(json.loads(payload_of(data)), Da1=-1.0)
    x = f.instance("x")
    status, bad = x.deserialize(envelope(data, json.dumps(payload).encode()))
    assert status == 0
    assert api.set_state(x, bad) == 3
    assert api.step(x, 0.0, H) == 3  # not initialized: the guard says so
    assert any("is not allowed in state instantiated" in m.lower() for _, m in f.log[-2:]), f.log[-3:]
    api.free_state(x, bad)
    x.free()


# -- the state machine state goes with a serialized state as with one in memory -----------------


def finish_initialization(api, fmu, i):
    """Initialization of an instance in Instantiated (the experiment's tolerance of FMI 2.0
    came with the state; FMI 3.0 passes it again)."""
    if api.number == 2:
        assert i.f.fmi2EnterInitializationMode(i.c) == 0, fmu.log[-3:]
        return i.f.fmi2ExitInitializationMode(i.c)
    assert i.enter_init(tolerance=TOLERANCE) == 0, fmu.log[-3:]
    return i.exit_init()


@pytest.mark.parametrize("path", ["in memory", "serialized"])
@pytest.mark.parametrize("name", CASES)
def test_a_state_taken_before_initialization_restores_instantiated(opened, name, path):
    """A state taken in Instantiated (parameters set, not initialized) and set into an instance
    in Step Mode puts it back into Instantiated: it initializes with the state's parameters
    and runs as one initialized with them. The serialized state used to come back in Step Mode
    (the first fmiXDoStep then discarded: "not initialized")."""
    api, fmu = opened
    f = fmu[name]
    parameters, inputs, outputs = CASES[name]
    a = f.instance("a")
    if api.number == 2:
        assert a.f.fmi2SetupExperiment(a.c, 1, TOLERANCE, 0.0, 0, 0.0) == 0
    assert a.set(**parameters) == 0, f.log[-3:]
    _, state = a.get_state()
    data = a.serialize(state)
    reference = initialized(api, f, parameters, TOLERANCE)
    b = into(api, f, "initialized")
    if path == "serialized":
        status, state = b.deserialize(data)
        assert status == 0, f.log[-3:]
    assert api.set_state(b, state) == 0, f.log[-3:]
    assert finish_initialization(api, f, b) == 0, f.log[-3:]
    for i in (reference, b):
        assert i.set(**inputs) == 0
    assert run(api, f, b, outputs, 0, AFTER) == run(api, f, reference, outputs, 0, AFTER)
    for i in (a, reference, b):
        i.free()


@pytest.mark.parametrize("saved", [0, 3, 64, -1])
def test_a_serialized_state_with_a_crafted_state_machine_state_is_refused(opened, saved):
    api, fmu = opened
    f = fmu["Reactor"]
    i = initialized(api, f)
    data = i.serialize(i.get_state()[1])
    n = len(f.log)
    status, _ = i.deserialize(envelope(data, payload_of(data), saved_state=saved))
    assert status == 3 and f"state machine state {saved} is none in which a state can be taken" in f.log[n][1], f.log[
        n:
    ]
    assert api.step(i, 0.0, H) == 0
    i.free()
