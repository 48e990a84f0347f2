"""A case's outputs as one set: its CSVs, JSON and figures are written into a private
staging folder and moved into ``artifacts/results`` and ``artifacts/figures`` together, only
once all of them are complete. A failed run leaves the previous set untouched and the rows of
the new set's runs in ``results/<file>.incomplete.csv``; a complete set removes the case's
stale incomplete files."""

import contextlib
import errno
import os
import shutil
import secrets
import threading
from pathlib import Path

FOLDERS = ("results", "figures")
INCOMPLETE = ".incomplete.csv"


class CaseOutputs:
    """The staged outputs of the case ``name`` under ``artifacts``.

    ``path(folder, file)`` gives where to write a file (``folder``: "results" or "figures");
    ``done(part)`` marks a part ("data", "figures") finished and moves the whole set into
    place once every part in ``parts`` is done; when that fails nothing of the set is moved
    but its rows (as ``fail()`` keeps them), the staging folder goes, the error is raised.
    ``fail()`` keeps the rows of failed runs and drops the rest. Thread-safe (figures may
    finish in another thread)."""

    def __init__(self, artifacts, name, parts=("data", "figures")):
        self.artifacts, self.name = Path(artifacts), name
        self.artifacts.mkdir(parents=True, exist_ok=True)
        self._todo = set(parts)
        self._lock = threading.Lock()
        self.committed = False
        self.error = None  # a failure to move the set, from another thread
        _remove_abandoned(self.artifacts, name)
        self.stage = _make_stage(self.artifacts, name)

    def path(self, folder, file):
        if folder not in FOLDERS:
            raise ValueError(f"folder {folder!r} (valid: {', '.join(FOLDERS)})")
        p = self.stage / folder / file
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def done(self, part):
        """Raises the failure to move the set into place - also to every later caller, in any
        thread (the helper's callback may have met it first)."""
        with self._lock:
            if self.error is not None:
                raise self.error
            self._todo.discard(part)
            if not self._todo and not self.committed and self.stage.is_dir():
                try:
                    self._commit()
                except BaseException as exc:  # noqa: B036 - kept for the other callers
                    self.error = exc
                    raise

    def _staged(self):
        return [
            (folder, p)
            for folder in FOLDERS
            if (self.stage / folder).is_dir()
            for p in sorted((self.stage / folder).iterdir())
        ]

    def _commit(self):
        """Move the staged set into place; on any failure nothing of it is moved (what can fail
        is checked first), the staging folder goes, and the error is raised."""
        try:
            staged = self._staged()
            results = self.artifacts / "results"
            names = {p.name for folder, p in staged if folder == "results"}
            # stale files of this case: incomplete rows and variants the case no longer has
            stale = [
                p
                for p in _files(results)
                if p.name not in names
                and (
                    p.name == f"{self.name}{INCOMPLETE}"
                    or (p.name.startswith(f"{self.name}__") and p.name.endswith(".csv"))
                )
            ]
            folders = [self.artifacts / f for f in sorted({folder for folder, _ in staged})]
            for folder in folders:  # what can fail, before anything is made or moved
                _folder(folder, make=False)
            for folder in folders:
                _folder(folder)
            for folder, p in staged:
                _check_target(self.artifacts / folder / p.name)
            # the JSON last: it is what the report reads
            for folder, p in sorted(staged, key=lambda fp: fp[1].suffix == ".json"):
                os.replace(p, self.artifacts / folder / p.name)
            for p in stale:
                p.unlink(missing_ok=True)
            self.committed = True
        except BaseException:
            self._keep_rows()  # (those not moved yet)
            raise
        finally:
            shutil.rmtree(self.stage, ignore_errors=True)

    def fail(self):
        """Keep every row computed, as ``<file>.incomplete.csv`` (the runs of the set that
        finished and the one that failed; the set they belong to is incomplete), and drop the
        rest; the previous complete set stays as it was. The staging folder goes whatever
        fails (a row file that cannot be moved is dropped with it)."""
        with self._lock:
            if self.committed or not self.stage.is_dir():
                return
            try:
                self._keep_rows()
            finally:
                self.discard()

    def _keep_rows(self):
        for p in _files(self.stage / "results"):
            if p.suffix != ".csv":
                continue
            name = p.name if p.name.endswith(INCOMPLETE) else p.name[: -len(".csv")] + INCOMPLETE
            with contextlib.suppress(OSError):
                _folder(self.artifacts / "results")
                _check_target(self.artifacts / "results" / name)
                os.replace(p, self.artifacts / "results" / name)

    def discard(self):
        shutil.rmtree(self.stage, ignore_errors=True)


def _make_stage(artifacts, name):
    """A new staging folder ``.<name>.staging.<pid>.<random>`` in ``artifacts``. Its name is
    known before it is made, so that a signal raised right after it is made (KeyboardInterrupt
    at the next bytecode, which ``tempfile.mkdtemp`` would lose the name in) removes it."""
    while True:
        stage = artifacts / f".{name}.staging.{os.getpid()}.{secrets.token_hex(4)}"
        try:
            os.mkdir(stage, 0o700)
            return stage
        except FileExistsError:
            continue
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise


def _files(folder):
    """The entries of ``folder`` in name order (none when it is not a folder); names are
    compared as text, never used as patterns (a case may be named ``*``)."""
    try:
        return sorted(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []


def _folder(path, make=True):
    """``path`` a folder (``make``: made if need be); a file there is refused by its name."""
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "is a file, not a folder", str(path))
    if make:
        path.mkdir(parents=True, exist_ok=True)


def _check_target(path):
    """A staged file can replace ``path``: nothing there, or a file (not a folder)."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(path))


def _remove_abandoned(artifacts, name):
    """Staging folders of ``name`` left by a process that no longer runs (killed, or
    interrupted at the moment its folder was made)."""
    prefix = f".{name}.staging."
    for p in _files(artifacts):
        if not p.name.startswith(prefix):
            continue
        pid = p.name[len(prefix) :].split(".")[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True
