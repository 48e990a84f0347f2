"""Files are written once, one way (cosim.files): whole or not at all, the
temporary file beside the target never left behind and never named in an error (issue 21, item 5)."""

import errno
import zipfile

import pytest

from cosim.files import ZIP_DATE, atomic_write_text, replacing, temporary_path, zip_bytes


def test_a_failure_leaves_the_target_as_it_was_and_no_temporary_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("before\n")
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted while writing")
    assert target.read_text() == "before\n" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    atomic_write_text(target, "after\n")
    assert target.read_text() == "after\n" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_an_error_names_the_target_not_the_temporary_file(tmp_path):
    target = tmp_path / "figure.png"
    temporary_path(target).mkdir()  # something in the way of the temporary file
    with pytest.raises(OSError) as exc:
        atomic_write_text(target, "x")
    assert exc.value.errno == errno.EISDIR and exc.value.filename == str(target), exc.value
    assert ".tmp" not in str(exc.value)


def test_zip_bytes_is_deterministic_and_keeps_order_and_modes():
    entries = {"b.txt": b"2", "a.txt": b"1", "binaries/x.so": b"\0"}
    order = ["b.txt", "a.txt", "binaries/x.so"]
    mode = lambda name: 0o755 if name.startswith("binaries/") else 0o644  # noqa: E731
    one, two = zip_bytes(entries, order, mode=mode), zip_bytes(dict(reversed(entries.items())), order, mode=mode)
    assert one == two
    import io

    z = zipfile.ZipFile(io.BytesIO(one))
    assert z.namelist() == order and all(i.date_time == ZIP_DATE for i in z.infolist())
    assert [i.external_attr >> 16 for i in z.infolist()] == [0o644, 0o644, 0o755]
