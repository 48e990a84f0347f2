"""Files written whole or not at all, and the one deterministic ZIP writer.

Every write goes to a temporary file beside its target (one naming pattern,
``.<name>.tmp<pid>``) and is renamed into place; a failure removes the temporary file and
names the target, never the temporary file. ZIP archives (FMUs, SSPs) get fixed dates, the
given order and fixed modes: the same content gives the same bytes.

Temporary folders (extracted FMUs and SSPs) are made by :func:`temporary_folder` and
removed by :func:`remove_temporary_folder`; whatever is left when the process ends - also
when a command is ended at once by a second signal (:func:`cosim.console.abort`) - is
removed then.
"""
import atexit
import contextlib
import io
import os
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

from . import console

ZIP_DATE = (1980, 1, 1, 0, 0, 0)        # the earliest date a ZIP entry can hold


def temporary_path(path):
    """Where ``path`` is written before it is renamed into place."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


@contextlib.contextmanager
def replacing(path):
    """``with replacing(path) as tmp:`` write ``tmp``; on leaving the block it replaces
    ``path`` (its folder made if need be). On any failure ``path`` is left as it was, the
    temporary file is removed, and an OSError names ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        try:
            yield tmp
            os.replace(tmp, path)
        except OSError as exc:
            if exc.errno is not None and exc.filename is not None and str(exc.filename) == str(tmp):
                raise type(exc)(exc.errno, exc.strerror, str(path)) from None
            raise
    finally:
        with contextlib.suppress(OSError):      # never masks the error that got here
            if tmp.is_file() or tmp.is_symlink():
                tmp.unlink()


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` through a temporary file beside it and a rename."""
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` through a temporary file beside it and a rename."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def zip_bytes(entries, order, *, mode=lambda name: 0o644, compresslevel=None, create_system=None):
    """The bytes of a ZIP archive of ``entries`` (``{name: bytes}``) in ``order``: deflated,
    dated :data:`ZIP_DATE`, file mode ``mode(name)``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in order:
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            if create_system is not None:
                info.create_system = create_system
            info.external_attr = mode(name) << 16
            z.writestr(info, entries[name], compresslevel=compresslevel)
    return buf.getvalue()


_TEMPORARY = set()                      # the temporary folders of this process, not yet removed
_TEMPORARY_LOCK = threading.Lock()


def temporary_folder(prefix):
    """A new temporary folder (in TMPDIR), removed at the latest when the process ends."""
    folder = tempfile.mkdtemp(prefix=prefix)
    with _TEMPORARY_LOCK:
        _TEMPORARY.add(folder)
    return folder


def remove_temporary_folder(folder):
    """Remove a folder of :func:`temporary_folder` (and forget it)."""
    with _TEMPORARY_LOCK:
        _TEMPORARY.discard(str(folder))
    shutil.rmtree(folder, ignore_errors=True)


def remove_temporary_folders():
    """Remove every temporary folder still there (at exit, and at a command's abort)."""
    with _TEMPORARY_LOCK:
        folders = list(_TEMPORARY)
        _TEMPORARY.clear()
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)


atexit.register(remove_temporary_folders)
console.always_at_abort(remove_temporary_folders)
