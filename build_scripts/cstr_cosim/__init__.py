"""The CSTR application on top of the generic master: case files, runs, metrics, figures, report."""
