"""Files written whole or not at all, the one deterministic ZIP writer, and ZIP archives read
within limits (:class:`Archive`).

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
import zlib
from dataclasses import dataclass
from pathlib import Path

from . import console
from .arguments import integer
from .errors import ArchiveError

ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest date a ZIP entry can hold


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
        with contextlib.suppress(OSError):  # never masks the error that got here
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


_TEMPORARY: set[str] = set()  # the temporary folders of this process, not yet removed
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


# -- archives (.fmu, .ssp) read within limits ------------------------------------------------
MAX_ENTRY_BYTES = 256 * 2**20  # what one entry may inflate to
MAX_EXTRACT_BYTES = 2**30  # what the entries read from one archive may inflate to, in all
MAX_ENTRIES = 65535  # the entries one archive may hold (a ZIP without ZIP64's)
_LIMIT_WORDS = {"max_entry_bytes": " per entry", "max_extract_bytes": " per archive", "max_entries": ""}
_CHUNK = 1 << 16


@dataclass(frozen=True)
class ArchiveLimits:
    """How much one archive (an ``.fmu``, an ``.ssp``, an FMU inside an ``.ssp``) may unpack to:
    ``max_entry_bytes`` per entry (256 MiB), ``max_extract_bytes`` for all the entries read from
    it (1 GiB), ``max_entries`` entries (65535). Sizes are the bytes actually inflated, counted
    while inflating; an entry whose header declares more is refused before it is read."""

    max_entry_bytes: int = MAX_ENTRY_BYTES
    max_extract_bytes: int = MAX_EXTRACT_BYTES
    max_entries: int = MAX_ENTRIES

    def __post_init__(self):
        for name in _LIMIT_WORDS:
            integer(name, getattr(self, name), minimum=1)


def size_text(n):
    """``n`` bytes in words: ``1 MiB (1048576 bytes)``."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.4g} {unit} ({n} bytes)"
    return f"{n} bytes"


def entry_path(name):
    """An entry's name as a relative path, the way ``zipfile`` extracts it (no empty, ``.``
    or ``..`` parts)."""
    return "/".join(p for p in name.replace("\\", "/").split("/") if p not in ("", ".", ".."))


class Archive:
    """A ZIP archive read within :class:`ArchiveLimits`. On opening, more than ``max_entries``
    entries, a name that is both a file and a folder (``a`` and ``a/b``) and a file name given
    twice are refused; :meth:`read` and :meth:`extract` refuse an entry whose header declares
    more than ``max_entry_bytes``, and count the bytes actually inflated, in chunks, against
    ``max_entry_bytes`` and (with every entry read before) ``max_extract_bytes``; an entry whose
    data does not match its header (``zipfile`` stops at the declared size and checks the
    CRC-32) is refused while it is read. Every refusal is a :class:`cosim.errors.ArchiveError`
    naming the archive, the entry and the keyword that raises the limit."""

    def __init__(self, path, limits=None):
        self.path = Path(path)
        self.label = self.path.name
        self.limits = limits if limits is not None else ArchiveLimits()
        self.used = 0
        try:
            self.zip = zipfile.ZipFile(self.path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise self.error(None, f"is not a readable zip archive: {exc}") from None
        try:
            self.infos = self.zip.infolist()
            self._check_names()
        except BaseException:
            self.zip.close()
            raise

    def error(self, entry, problem, limit=None):
        if limit is None:
            return ArchiveError(self.label, entry, problem)
        value = getattr(self.limits, limit)
        return ArchiveError(
            self.label, entry, problem, f"{limit}= raises it if the archive is trusted", limit=limit, value=value
        )

    def _over(self, entry, what, limit):
        value = getattr(self.limits, limit)
        shown = f"{value} entries" if limit == "max_entries" else size_text(value)
        return self.error(entry, f"{what}, over the limit of {shown}{_LIMIT_WORDS[limit]}", limit)

    def _check_names(self):
        if len(self.infos) > self.limits.max_entries:
            raise self._over(None, f"holds {len(self.infos)} entries", "max_entries")
        files, folders = set(), set()
        for info in self.infos:
            name = entry_path(info.filename)
            parts = name.split("/")
            folders.update("/".join(parts[:k]) for k in range(1, len(parts)))
            if info.is_dir():
                folders.add(name)
            elif not name:
                raise self.error(info.filename, "names no file inside the archive", None)
            elif name in files:
                raise self.error(info.filename, "is in the archive twice", None)
            else:
                files.add(name)
        both = sorted(files & folders)
        if both:
            inside = next(i.filename for i in self.infos if entry_path(i.filename).startswith(both[0] + "/"))
            raise ArchiveError(
                self.label,
                both[0],
                f"is both a file and a folder (of {inside!r})",
                "each name a file or a folder, not both",
            )

    def declared(self, infos):
        """Refuse, before anything is read, entries whose headers declare more than the limits."""
        total = self.used
        for info in infos:
            if info.file_size > self.limits.max_entry_bytes:
                raise self._over(info.filename, f"declares {size_text(info.file_size)}", "max_entry_bytes")
            total += info.file_size
            if total > self.limits.max_extract_bytes:
                raise self._over(
                    info.filename,
                    f"declares {size_text(info.file_size)}, {size_text(total)} with the entries before it",
                    "max_extract_bytes",
                )

    def chunks(self, info):
        """The inflated bytes of an entry, in chunks, each counted before it is given."""
        self.declared([info])
        n = 0
        try:
            with self.zip.open(info) as f:
                while True:
                    chunk = f.read(_CHUNK)
                    if not chunk:
                        return
                    n += len(chunk)
                    self.used += len(chunk)
                    if n > self.limits.max_entry_bytes:
                        raise self._over(
                            info.filename, f"inflates to more than {size_text(n - len(chunk))}", "max_entry_bytes"
                        )
                    if self.used > self.limits.max_extract_bytes:
                        raise self._over(
                            info.filename,
                            f"inflates the entries read to more than {size_text(self.used - len(chunk))}",
                            "max_extract_bytes",
                        )
                    yield chunk
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError) as exc:
            raise self.error(
                info.filename, f"cannot be inflated: it is damaged or its header does not match it ({exc})"
            ) from None

    def read(self, info):
        """The bytes of an entry (a small file: an .ssd, .ssv, .ssm)."""
        return b"".join(self.chunks(info))

    def extract(self, info, folder):
        """Write an entry under ``folder`` (at :func:`entry_path` of its name); returns the path."""
        target = Path(folder, *entry_path(info.filename).split("/"))
        if info.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, "wb") as dst:
            for chunk in self.chunks(info):
                dst.write(chunk)
        return target

    def close(self):
        self.zip.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def fmu_entries(archive):
    """The entries of an FMU's archive that running it here needs: all but documentation/,
    sources/ and other platforms' binaries."""
    import fmpy

    keep_binaries = (f"binaries/{fmpy.platform}/", f"binaries/{fmpy.platform_tuple}/")  # FMI 2.0, 3.0
    out = []
    for info in archive.infos:
        name = entry_path(info.filename)
        if not (
            name.startswith(("documentation/", "sources/"))
            or (name.startswith("binaries/") and not name.startswith(keep_binaries))
        ):
            out.append(info)
    return out


def model_description(path, limits=None):
    """fmpy's model description of the FMU at ``path``, once its archive is within ``limits``
    as far as its headers tell (see :class:`Archive`: the entries :func:`fmu_entries` names,
    as declared; fmpy's reading of modelDescription.xml stops at the size its header declares)."""
    from fmpy import read_model_description

    if not zipfile.is_zipfile(path):
        return read_model_description(str(path))  # fmpy's own words for what it is not
    with Archive(path, limits) as archive:
        archive.declared(fmu_entries(archive))
    return read_model_description(str(path))
