"""The CSTR application on top of the generic master: case files, runs, metrics, figures, report."""

if __name__ != "cstr_cosim":      # one module, one name: the files of this package are importable once
    raise ImportError(f"{__name__} is the package cstr_cosim (cosim/cstr/): import cstr_cosim")
