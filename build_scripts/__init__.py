"""Build scripts for the project's FMUs (pythonfmu)."""

if __name__ != "cstr_cosim.fmu_build":      # one module, one name: the files of this package are importable once
    raise ImportError(f"{__name__} is the package cstr_cosim.fmu_build (build_scripts/): import cstr_cosim.fmu_build")
