"""Reading the application's text files (its artifacts, a sweep's partial table) with the
file named when its bytes are not UTF-8: :func:`read_text` raises :class:`NotUtf8Error`, which
carries the path, in place of a bare :class:`UnicodeDecodeError` that does not."""

from pathlib import Path


class NotUtf8Error(ValueError):
    """A file that is not UTF-8 text: ``path``, and where its bytes stop decoding."""

    def __init__(self, path, exc):
        self.path, self.reason, self.start = Path(path), exc.reason, exc.start
        super().__init__(f"{path}: is not UTF-8 text ({exc.reason} at byte {exc.start})")


def read_text(path, newline=None):
    """The text of ``path`` (UTF-8; line ends translated to ``\\n`` as :func:`open` does,
    untranslated with ``newline=""``); raises :class:`NotUtf8Error` naming the file and the
    offset in it where its bytes stop decoding."""
    if newline not in (None, ""):
        raise ValueError(f"newline={newline!r}: None or ''")
    try:
        text = Path(path).read_bytes().decode("utf-8")  # whole: the offset is the file's
    except UnicodeDecodeError as exc:
        raise NotUtf8Error(path, exc) from None
    return text if newline == "" else text.replace("\r\n", "\n").replace("\r", "\n")
