"""What a study writes: its table (``results.csv``, and ``results.partial.csv`` with
``results.partial.key`` while it runs, or after it was stopped: a rerun of the same settings
resumes from them), ``summary.json``, its figures and report section."""

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from cosim.files import atomic_write_text


from .studies import columns
from .row_status import RowStatus
from .text_files import read_text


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
PARTIAL_KEY = "results.partial.key"  # what the partial table's rows were computed from


def settings_key(study, fmu_dir):
    """A digest of everything a study's rows depend on: its runs and their validated cases
    (every setting), its table's columns and the bytes of the FMUs the runs use."""
    import hashlib
    from .fmu_sets import case_fmus

    h = hashlib.sha256(repr((columns(study), study.runs, [repr(c) for c in study.cases])).encode())
    for path in sorted({str(Path(p).resolve()) for c in study.cases for p in case_fmus(c, fmu_dir).values()}):
        h.update(Path(path).read_bytes() if Path(path).is_file() else b"missing")
    return h.hexdigest()


def _parsed(text):
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return text


def resumable_rows(study, out_dir, key):
    """``(rows, note)``: the finished rows of ``<out>/results.partial.csv`` (a sweep interrupted
    or failed before) when they were computed with the same settings (``key``:
    :func:`settings_key`), to be kept instead of run again - runs lost to the infrastructure
    are run again; ``note``: one line saying what was done with the file (None: no file)."""
    from .studies import plain_value

    path = Path(out_dir) / PARTIAL
    if not path.is_file():
        return [], None
    key_path = Path(out_dir) / PARTIAL_KEY
    stored = read_text(key_path).strip() if key_path.is_file() else None
    if stored != key:
        return [], f"{path} is from other settings (the study, its cases or the FMUs changed): not resumed, replaced"
    cols = columns(study)
    lines = list(csv.reader(io.StringIO(read_text(path, newline=""), newline="")))
    if not lines or lines[0] != cols:
        return [], f"{path} has other columns: not resumed, replaced"
    rows = {}
    for cells in lines[1:]:
        if len(cells) != len(cols) or not cells[0].isdigit() or int(cells[0]) >= len(study.runs):
            continue  # (a line cut by the end of the process)
        index = int(cells[0])
        row = {"run": index}
        for c, text in zip(cols[1:], cells[1:]):
            row[c] = _parsed(text) if c not in ("status", "error") else text
        case = study.cases[index]
        for k, v in study.runs[index].items():  # the values as a run gives them
            table, name = k.split(".", 1)
            row[k] = getattr(case, table).get(name, plain_value(v))
        if any(str(_cell(row[k])) != cells[cols.index(k)] for k in study.runs[index]):
            return [], f"{path} does not match the study's runs: not resumed, replaced"
        if row["status"] != RowStatus.INFRA:
            rows[index] = row
    kept = [rows[i] for i in sorted(rows)]
    return kept, (f"resuming from {path}: {len(kept)} of {len(study.runs)} runs already done" if kept else None)


class PartialTable:
    """The append-only table of a running sweep, ``<out>/results.partial.csv``: every row is
    written and flushed as it finishes (in completion order), so an interrupted or failed
    sweep keeps every finished run; ``results.partial.key`` beside it says what settings the
    rows are of, so that a rerun resumes (:func:`resumable_rows`). ``kept``: rows of such a
    table, written first. :func:`write_outputs` replaces both with the final table."""

    def __init__(self, study, out_dir, key=None, kept=()):
        self.cols = columns(study)
        self.path = Path(out_dir) / PARTIAL
        self.path.parent.mkdir(parents=True, exist_ok=True)
        key_path = Path(out_dir) / PARTIAL_KEY
        if key is not None:
            atomic_write_text(key_path, key + "\n")
        else:
            key_path.unlink(missing_ok=True)
        self._file = open(self.path, "w", newline="")
        self._file.write(_csv_lines(self.cols, [dict(zip(self.cols, self.cols))]) + _csv_lines(self.cols, kept))
        self._file.flush()
        self.rows = len(kept)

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
    from . import report_text, study_figures

    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.csv", table_csv(study, rows))
    (out_dir / PARTIAL).unlink(missing_ok=True)
    (out_dir / PARTIAL_KEY).unlink(missing_ok=True)
    summaries = []
    for fig in study.figures:
        summaries.append(study_figures.draw(study, rows, fig, out_dir))
    failed = [r for r in rows if r["status"] != RowStatus.OK]
    doc = {
        "study": study.name,
        "description": study.description,
        "runs": len(rows),
        "failed": len(failed),
        "figures": summaries,
    }
    atomic_write_text(out_dir / "summary.json", json.dumps(_strict(doc), indent=2, default=str, allow_nan=False) + "\n")
    atomic_write_text(out_dir / "section.md", report_text.section(study, rows, summaries))
    return doc
