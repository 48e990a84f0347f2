"""What a study writes: its table (``results.csv``, and ``results.partial.csv`` while it
runs), ``summary.json``, its figures and report section."""
import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from cosim.files import atomic_write_text


from .studies import columns


def _cell(v):
    """A table cell: numbers as plain decimal text (never a numpy repr), booleans as
    True/False, missing values empty."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return str(int(v))
    return v


def _csv_lines(cols, rows):
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    for r in rows:
        writer.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def table_csv(study, rows):
    cols = columns(study, rows)
    return _csv_lines(cols, [dict(zip(cols, cols))]) + _csv_lines(cols, rows)


PARTIAL = "results.partial.csv"


class PartialTable:
    """The append-only table of a running sweep, ``<out>/results.partial.csv``: every row is
    written and flushed as it finishes (in completion order), so an interrupted or failed
    sweep keeps every finished run. :func:`write_outputs` replaces it with the final table."""

    def __init__(self, study, out_dir):
        self.cols = columns(study)
        self.path = Path(out_dir) / PARTIAL
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", newline="")
        self._file.write(_csv_lines(self.cols, [dict(zip(self.cols, self.cols))]))
        self._file.flush()
        self.rows = 0

    def __call__(self, row):
        self._file.write(_csv_lines(self.cols, [row]))
        self._file.flush()
        self.rows += 1

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _strict(value):
    """``value`` for strict JSON: non-finite numbers (no value, or an infinite limit) as
    null, numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_outputs(study, rows, out_dir):
    """Table, figures, summary and the report section, each written atomically."""
    from . import study_figures
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.csv", table_csv(study, rows))
    (out_dir / PARTIAL).unlink(missing_ok=True)
    summaries = []
    for fig in study.figures:
        summaries.append(study_figures.draw(study, rows, fig, out_dir))
    failed = [r for r in rows if r["status"] != "ok"]
    doc = {"study": study.name, "description": study.description, "runs": len(rows),
           "failed": len(failed), "figures": summaries}
    atomic_write_text(out_dir / "summary.json", json.dumps(_strict(doc), indent=2, default=str,
                                                           allow_nan=False) + "\n")
    atomic_write_text(out_dir / "section.md", study_figures.section(study, rows, summaries))
    return doc
