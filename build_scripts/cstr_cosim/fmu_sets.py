"""The built FMU sets (one per FMI version, with their closed-loop SSP, rebuilt when missing
or stale) and the FMUs a case uses, checked before it runs."""

from pathlib import Path

from cosim.files import atomic_write_text

from .cases import LAWS, MODEL_EXCHANGE
from .text_files import read_text

STAMP = ".build-stamp"


# FMI version -> (FMU folder, closed-loop SSP) under the artifacts folder; the SSP of the FMI 3.0
# set is an SSP 2.0 file (SSP 2.0 carries FMI 3.0 FMUs), the FMI 2.0 one SSP 1.0
FMU_SETS = {2: ("fmus", "CSTRClosedLoop.ssp", "1.0"), 3: ("fmus3", "CSTRClosedLoopFMI3.ssp", "2.0")}
# the continuous-time closed loop the paper analyses: the FMI 3.0 Reactor and Controller as
# Model Exchange components of one SSP 2.0 file (built with the FMI 3.0 set)
ME_SSP = "CSTRClosedLoopME.ssp"


def ensure_built(artifacts, force=False, log=print, fmi=2):
    """Build the FMUs of FMI version ``fmi`` (2 or 3; ``None``: both) and their closed-loop SSP
    unless they are there and up to date (each set's stamp holds
    :func:`cstr_cosim.fmu_build.build.source_digest` of its specs, a hash of content); returns
    the FMU folder and SSP of version ``fmi`` (of 2.0 for ``None``)."""
    from .fmu_build.build import FMUS, FMUS3, build_all, source_digest
    from .fmu_build.closed_loop import build_closed_loop_me_ssp, build_closed_loop_ssp

    out = {}
    for version in (2, 3) if fmi is None else (fmi,):
        folder, ssp_name, ssp_version = FMU_SETS[version]
        specs = FMUS3 if version == 3 else FMUS
        fmu_dir = Path(artifacts) / folder
        ssp = Path(artifacts) / "ssp" / ssp_name
        digest = source_digest(list(specs.values()))
        stamp = fmu_dir / STAMP
        fresh = (
            not force
            and stamp.is_file()
            and read_text(stamp).strip() == digest
            and ssp.is_file()
            and (version == 2 or ssp.with_name(ME_SSP).is_file())
            and all((fmu_dir / f"{n}.fmu").is_file() for n in specs)
        )
        if not fresh:
            for name, path in build_all(fmu_dir, fmi=version).items():
                log(f"built {path}")
            log(f"built {build_closed_loop_ssp(fmu_dir, ssp, version=ssp_version)}")
            if version == 3:
                me_ssp = ssp.with_name(ME_SSP)
                log(f"built {build_closed_loop_me_ssp(fmu_dir, me_ssp)}")
            atomic_write_text(stamp, digest + "\n")
        out[version] = (fmu_dir, ssp)
    return out[fmi or 2]


def runs_as_model_exchange(case):
    return case.experiment.get("method") == MODEL_EXCHANGE


def case_fmu_dir(case, fmu_dir):
    """The FMU set a run of ``case`` uses: ``fmu_dir``, but for a case run as Model Exchange the
    FMI 3.0 set of the same artifacts folder when ``fmu_dir`` is its FMI 2.0 set (pythonfmu 0.7.0's
    FMI 2.0 FMUs are co-simulation only)."""
    fmu_dir = Path(fmu_dir)
    if runs_as_model_exchange(case) and fmu_dir.name == FMU_SETS[2][0]:
        return fmu_dir.parent / FMU_SETS[3][0]
    return fmu_dir


def ensure_built_for(artifacts, cases, log=print, fmi=2):
    """:func:`ensure_built` of the set ``fmi``, and of the FMI 3.0 set too when one of ``cases``
    runs as Model Exchange; returns what ensure_built returns for ``fmi``."""
    if fmi != 3 and any(runs_as_model_exchange(c) for c in cases):
        ensure_built(artifacts, log=log, fmi=3)
    return ensure_built(artifacts, log=log, fmi=fmi)


def case_fmus(case, fmu_dir, law=None):
    """``{role: path}`` of the FMUs one run of ``case`` uses: the built ones in ``fmu_dir``
    (:func:`case_fmu_dir`) unless the case's ``[fmus]`` table names others."""
    fmu_dir = case_fmu_dir(case, fmu_dir)
    law = law or case.controller["law"]
    files = {
        "reactor": fmu_dir / "Reactor.fmu",
        "controller": fmu_dir / f"{LAWS[law]}.fmu",
        "reference": fmu_dir / "Reference.fmu",
        "sensor": fmu_dir / "Sensor.fmu",
        **case.fmus,
    }
    roles = (
        ["reactor", "controller"]
        + (["sensor"] if case.sensor else [])
        + (["reference"] if case.uses_reference_fmu else [])
    )
    return {role: files[role] for role in roles}


def _case_key(run, param):
    """The case-file key a closed-loop parameter (``component.variable``) comes from."""
    role, var = param.split(".", 1)
    if role == "reactor":
        key = "plant.w0" if var in ("w1_0", "w2_0") else f"plant.{var}"
    elif role == "controller":
        key = "reference.w2d" if var == "w2d" else f"controller.{var}"
    else:
        key = f"{role}.{var}"
    return key if run == "main" or role in ("sensor", "reference") else f"variants.{run}.{key}"


def _bound(text):
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None


def check_case_fmus(case, fmu_dir):
    """Before any run of ``case``: every FMU it uses is a readable FMU with the variables the
    closed loop sets (else a CaseError naming the component, the file and, when the case gave
    it, the ``fmus.<role>`` key), and every value is within the min .. max its model
    description declares (the FMU's own range, so that the case check and the FMU cannot
    disagree; a CaseError naming the case key)."""
    from cosim.files import model_description
    from .cases import CaseError

    variables = {}
    for run, (plant, controller) in case.runs().items():
        files = case_fmus(case, fmu_dir, controller["law"])

        def where(role):
            return (f"fmus.{role}" if role in case.fmus else "FMU") + f" (component {role!r}, {files[role]})"

        for role, f in files.items():
            if f in variables:
                continue
            try:
                md = model_description(f)  # within cosim's archive limits
            except Exception as exc:  # fmpy raises plain exceptions for broken archives
                raise CaseError(
                    case.path, where(role), "is not a readable FMU: " + " ".join(str(exc).split())[:200]
                ) from None
            variables[f] = {v.name: v for v in md.modelVariables}
        for param, value in case.fmu_parameters(plant, controller).items():
            role, name = param.split(".", 1)
            var = variables[files[role]].get(name)
            if var is None:
                raise CaseError(
                    case.path,
                    where(role),
                    f"has no variable {name!r}",
                    f"an FMU of the {role} (the built one: leave fmus.{role} out)",
                )
            lo, hi = _bound(var.min), _bound(var.max)
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                lo_t = var.min if lo is not None else "-inf"
                hi_t = var.max if hi is not None else "inf"
                raise CaseError(
                    case.path,
                    _case_key(run, param),
                    f"{value!r} is outside the range of {param} in {Path(files[role]).name}",
                    f"{lo_t} .. {hi_t}",
                )


def fmi_version(fmu_dir):
    """The fmiVersion of the FMU set a case ran on (``cstr-cosim run --fmi``), as its Reactor says."""
    from fmpy import read_model_description

    return read_model_description(str(Path(fmu_dir) / "Reactor.fmu"), validate=False).fmiVersion
