"""Every archive (.ssp, .fmu, an FMU inside an .ssp) is read within
limits counted while inflating, refused by name with exit status 2 (the archive, the entry, the
limit and the option that raises it), with bounded reading and no extracted folder left
behind; a name that is both a file and a folder is refused the same way, never "unexpected" (issue 27 items 6 and 8)."""

import io
import struct
import subprocess
import sys
import tempfile
import tracemalloc
import zipfile
from pathlib import Path

import pytest

import cosim
from cosim import files
from cosim.errors import ArchiveError, SystemDescriptionError

REF = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
MB = 2**20
BIG = 50 * MB  # zeros: deflate to about 50 KB

SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0" name="s">
  <ssd:System name="s"><ssd:Elements>
    <ssd:Component name="{name}" source="resources/{fmu}"/>
  </ssd:Elements></ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1"><ssd:Annotations>
    <ssc:Annotation type="org.cstr-cosim.experiment"><cc:Experiment xmlns:cc="urn:cstr-cosim:experiment"
        stepSize="0.5"/></ssc:Annotation>
  </ssd:Annotations></ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""


def _zip(path, entries):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries:
            z.writestr(name, data)
    return path


def _fmu_entries(src, extra=(), md=lambda data: data):
    """The entries of a Reference FMU, modelDescription.xml passed through ``md``, plus ``extra``."""
    with zipfile.ZipFile(src) as z:
        out = [(i.filename, md(z.read(i)) if i.filename == "modelDescription.xml" else z.read(i)) for i in z.infolist()]
    return out + list(extra)


def _lying(entry, data, declared):
    """A zip archive of one entry whose headers declare ``declared`` bytes for ``data``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(entry, data)
    raw = bytearray(buf.getvalue())
    struct.pack_into("<I", raw, raw.find(b"PK\x01\x02") + 24, declared)  # central directory
    struct.pack_into("<I", raw, raw.find(b"PK\x03\x04") + 22, declared)  # local header
    return bytes(raw)


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """A temp folder of this test alone, for this process and the command lines it runs."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    monkeypatch.setenv("TMPDIR", str(folder))
    return folder


def cosim_cli(*args, cwd):
    proc = subprocess.run(
        [sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd
    )
    return proc.returncode, proc.stderr.strip()


def _refused(code, err, *words):
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "unexpected" not in err and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def _peak(fn):
    """(what fn raised, the peak of Python memory allocated while it ran; a first call, not
    measured, imports what it needs)."""
    try:
        fn()
    except Exception:  # noqa: BLE001 - measured below
        pass
    tracemalloc.start()
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 - returned to the test
        raised = exc
    else:
        raised = None
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return raised, peak


def test_the_defaults_are_the_documented_ones():
    limits = files.ArchiveLimits()
    assert (limits.max_entry_bytes, limits.max_extract_bytes, limits.max_entries) == (256 * MB, 1024 * MB, 65535)
    for bad in (0, -1, 1.5, True, "1M"):
        with pytest.raises(SystemDescriptionError, match="max_entry_bytes"):
            files.ArchiveLimits(max_entry_bytes=bad)
    text = subprocess.run(
        [sys.executable, "-m", "cosim", "simulate", "--help"], capture_output=True, text=True, timeout=120
    ).stdout
    for words in (
        "--max-entry-bytes",
        "default 256M",
        "--max-extract-bytes",
        "default 1G",
        "--max-entries",
        "default 65535",
    ):
        assert words in text, words


def test_an_ssd_bomb_is_refused_by_name_before_it_is_read(tmp_path, private_tmp):
    bomb = _zip(tmp_path / "bomb.ssp", [("SystemStructure.ssd", b"\0" * BIG)])
    assert bomb.stat().st_size < 200_000
    raised, peak = _peak(lambda: cosim.load_system(bomb, max_entry_bytes=MB))
    assert isinstance(raised, ArchiveError), raised
    assert (raised.archive, raised.entry, raised.limit, raised.value) == (
        "bomb.ssp",
        "SystemStructure.ssd",
        "max_entry_bytes",
        MB,
    )
    assert peak < 8 * MB, peak  # never read whole (50 MB)
    code, err = cosim_cli("validate", bomb, "--max-entry-bytes", "1M", cwd=tmp_path)
    _refused(code, err, "bomb.ssp", "'SystemStructure.ssd'", "50 MiB", "1 MiB", "--max-entry-bytes")
    assert list(private_tmp.iterdir()) == []


@pytest.mark.slow
def test_an_entry_whose_header_lies_about_its_size_is_refused_with_bounded_reading(tmp_path, private_tmp):
    liar = tmp_path / "liar.ssp"
    liar.write_bytes(_lying("SystemStructure.ssd", b"\0" * BIG, 1000))
    assert zipfile.ZipFile(liar).getinfo("SystemStructure.ssd").file_size == 1000
    raised, peak = _peak(lambda: cosim.load_system(liar, max_entry_bytes=MB))
    assert isinstance(raised, ArchiveError) and raised.entry == "SystemStructure.ssd", raised
    assert peak < 8 * MB, peak
    code, err = cosim_cli("validate", liar, "--max-entry-bytes", "1M", cwd=tmp_path)
    _refused(code, err, "liar.ssp", "'SystemStructure.ssd'", "header does not match")
    code, err = cosim_cli("validate", liar, cwd=tmp_path)  # the default limits: the same
    _refused(code, err, "liar.ssp", "'SystemStructure.ssd'")
    assert list(private_tmp.iterdir()) == []


@pytest.mark.slow
def test_an_fmu_inside_an_ssp_is_read_within_the_limits_too(tmp_path, private_tmp):
    inner = _zip(tmp_path / "Big.fmu", _fmu_entries(REF / "Feedthrough.fmu", [("resources/big.bin", b"\0" * BIG)]))
    ssp = _zip(
        tmp_path / "nested.ssp",
        [("SystemStructure.ssd", SSD.format(name="f", fmu="Big.fmu")), ("resources/Big.fmu", inner.read_bytes())],
    )
    code, err = cosim_cli("simulate", ssp, "--max-entry-bytes", "1M", cwd=tmp_path)
    _refused(code, err, "Big.fmu", "'resources/big.bin'", "50 MiB", "1 MiB", "--max-entry-bytes")
    assert list(private_tmp.iterdir()) == []  # neither the .ssp's folder nor the FMU's
    code, err = cosim_cli("simulate", ssp, "--max-extract-bytes", "20M", cwd=tmp_path)
    _refused(code, err, "Big.fmu", "'resources/big.bin'", "20 MiB", "per archive", "--max-extract-bytes")
    assert list(private_tmp.iterdir()) == []
    size = inner.stat().st_size  # the .ssp's own total
    code, err = cosim_cli("simulate", ssp, "--max-extract-bytes", size - 1, cwd=tmp_path)
    _refused(code, err, "nested.ssp", "'resources/Big.fmu'", f"({size - 1} bytes) per archive", "--max-extract-bytes")
    assert list(private_tmp.iterdir()) == []
    code, err = cosim_cli("simulate", ssp, cwd=tmp_path)  # within the defaults: it runs
    assert code == 0, err
    assert list(private_tmp.iterdir()) == []


@pytest.mark.slow
def test_an_fmu_over_the_limits_is_refused_by_name(tmp_path, private_tmp):
    big_md = _zip(
        tmp_path / "Md.fmu",
        _fmu_entries(
            REF / "BouncingBall.fmu",
            md=lambda d: d.replace(b"<ModelVariables>", b"<!--" + b" " * BIG + b"--><ModelVariables>"),
        ),
    )
    code, err = cosim_cli("validate", big_md, "--max-entry-bytes", "1M", cwd=tmp_path)
    _refused(code, err, "Md.fmu", "'modelDescription.xml'", "1 MiB", "--max-entry-bytes")
    raised, peak = _peak(lambda: cosim.load_system(big_md, max_entry_bytes=MB))
    assert isinstance(raised, ArchiveError) and raised.entry == "modelDescription.xml" and peak < 8 * MB
    code, err = cosim_cli("simulate", REF / "BouncingBall.fmu", "--max-entries", "5", cwd=tmp_path)
    _refused(code, err, "BouncingBall.fmu", "holds 16 entries", "5 entries", "--max-entries")
    liar = _zip(tmp_path / "Liar.fmu", _fmu_entries(REF / "BouncingBall.fmu"))
    raw = bytearray(liar.read_bytes())
    at = raw.find(b"PK\x01\x02" + raw[raw.find(b"PK\x03\x04") + 4 : raw.find(b"PK\x03\x04") + 4])  # the first entry's
    struct.pack_into("<I", raw, at + 24, 10)  # modelDescription.xml declared as 10 bytes
    liar.write_bytes(bytes(raw))
    code, err = cosim_cli("simulate", liar, cwd=tmp_path)
    assert code == 2 and "Liar.fmu" in err and "unexpected" not in err, err
    with zipfile.ZipFile(REF / "BouncingBall.fmu") as z:
        so = next(i for i in z.infolist() if i.filename.endswith(".so"))
    code, err = cosim_cli("simulate", REF / "BouncingBall.fmu", "--max-extract-bytes", str(so.file_size), cwd=tmp_path)
    _refused(code, err, "BouncingBall.fmu", f"'{so.filename}'", "per archive", "--max-extract-bytes")
    assert list(private_tmp.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("value", ["0", "-1", "1X", "1.5M", ""])
def test_a_bad_limit_option_is_a_usage_error(tmp_path, value):
    code, err = cosim_cli("validate", REF / "BouncingBall.fmu", "--max-entry-bytes", value, cwd=tmp_path)
    _refused(code, err, "--max-entry-bytes")


# -- item 8: a name that is both a file and a folder ------------------------------------------


def test_an_fmu_entry_that_is_both_a_file_and_a_folder_is_refused_by_name(tmp_path, private_tmp):
    fmu = _zip(
        tmp_path / "Clash.fmu", _fmu_entries(REF / "Feedthrough.fmu", [("resources/a", b"1"), ("resources/a/b", b"2")])
    )
    code, err = cosim_cli("simulate", fmu, cwd=tmp_path)
    _refused(code, err, "Clash.fmu", "'resources/a'", "both a file and a folder", "'resources/a/b'")
    with pytest.raises(ArchiveError, match="both a file and a folder"):
        cosim.load_system(fmu)
    dots = _zip(tmp_path / "Dots.fmu", _fmu_entries(REF / "Feedthrough.fmu", [("..", b"1")]))
    code, err = cosim_cli("simulate", dots, cwd=tmp_path)
    _refused(code, err, "Dots.fmu", "'..'", "names no file")
    assert list(private_tmp.iterdir()) == []


@pytest.mark.filterwarnings("ignore:Duplicate name")
def test_an_ssp_entry_that_is_both_a_file_and_a_folder_is_refused_by_name(tmp_path, private_tmp):
    feed = (REF / "Feedthrough.fmu").read_bytes()
    ssp = _zip(
        tmp_path / "clash.ssp",
        [
            ("SystemStructure.ssd", SSD.format(name="f", fmu="F.fmu")),
            ("resources/F.fmu", feed),
            ("resources/F.fmu/x", b"x"),
        ],
    )
    code, err = cosim_cli("simulate", ssp, cwd=tmp_path)
    _refused(code, err, "clash.ssp", "'resources/F.fmu'", "both a file and a folder")
    twice = _zip(
        tmp_path / "twice.ssp",
        [
            ("SystemStructure.ssd", SSD.format(name="f", fmu="F.fmu")),
            ("resources/F.fmu", feed),
            ("resources/F.fmu", b"other"),
        ],
    )
    code, err = cosim_cli("simulate", twice, cwd=tmp_path)
    _refused(code, err, "twice.ssp", "'resources/F.fmu'", "in the archive twice")
    assert list(private_tmp.iterdir()) == []
