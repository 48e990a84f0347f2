"""The README and the manual (docs/*.md, ARCHITECTURE.md, CONTRIBUTING.md, CHANGELOG.md) say
only what is so: their Python snippets run as printed (from a folder holding what
`cstr-cosim build` writes) and print what their comments say; every `cstr-cosim` and
`python -m cosim` command they show is a command of ours with options it has; every file of
the repository they name exists; every `cosim.` / `cstr_cosim.` / `cstr_sfl.` name they give
can be imported. (Issue 14 for the snippets; issue 28 item 7 for the rest and for docs/.)"""

import argparse
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = ["README.md", "ARCHITECTURE.md", "CONTRIBUTING.md", "CHANGELOG.md"] + sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md")
)
TEXT = {page: (ROOT / page).read_text() for page in PAGES}


def python_snippets(text):
    """The indented code blocks of ``text`` that are Python (they start with an import)."""
    blocks, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("    ") or (current and not line.strip()):
            current.append(line[4:])
            continue
        if current:
            blocks.append("\n".join(current).strip("\n") + "\n")
        current = []
    return [b for b in blocks if re.match(r"(import|from) \w", b)]


def code_blocks(text):
    """The indented code blocks of ``text`` (each a string)."""
    return [b for b in re.findall(r"(?:^(?: {4}.*| *)\n)+", text + "\n", re.M) if b.strip()]


def spans(text):
    """The inline code spans of ``text``."""
    return re.findall(r"`([^`\n]+)`", text)


SNIPPETS = [(page, s) for page in PAGES for s in python_snippets(TEXT[page])]


def test_the_manual_has_its_python_snippets():
    by_page = {page: [s for p, s in SNIPPETS if p == page] for page in PAGES}
    assert any("simulate_fmu" in s for s in by_page["docs/hosts.md"])
    assert any("cosim.simulate" in s for s in by_page["docs/master.md"])
    assert any("cosim.Simulation" in s for s in by_page["docs/master.md"])
    assert len(SNIPPETS) >= 5


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    proc = subprocess.run(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(folder / "artifacts"), "build"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(SNIPPETS)), ids=[f"{p}-{i}" for i, (p, _) in enumerate(SNIPPETS)])
def test_snippet_runs_as_printed(built, index):
    page, snippet = SNIPPETS[index]
    proc = subprocess.run([sys.executable, "-c", snippet], cwd=built, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{page}, snippet {index}:\n{snippet}\n{proc.stderr}"


@pytest.mark.slow
def test_the_printed_comment_of_the_master_snippet_is_what_it_prints(built):
    snippet = next(s for _, s in SNIPPETS if "print(res.status, res.message)" in s)
    promised = re.search(r"print\(res.status, res.message\)\s+# (.*)", snippet).group(1).strip()
    code = snippet.split("print(res.status, res.message)")[0] + "print(res.status, res.message)\n"
    proc = subprocess.run([sys.executable, "-c", code], cwd=built, capture_output=True, text=True, timeout=600)
    assert proc.stdout.strip().replace(" ", "") == promised.replace(",", "").replace(" ", "")


# --- commands and their options -------------------------------------------------------------


def _parsers():
    from cosim.cli import build_parser as cosim_parser
    from cstr_cosim.cli import build_parser as cstr_parser

    out = {}
    for prog, parser in (("cstr-cosim", cstr_parser()), ("python -m cosim", cosim_parser())):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        out[prog] = (parser, sub.choices)
    out["python -m cstr_cosim"] = out["cstr-cosim"]
    return out


PARSERS = _parsers()
COMMAND = re.compile(r"^\s*(cstr-cosim|python -m cstr_cosim|python -m cosim)(?= |$)(.*)$")
STOP = {"|", "&&", ";", "#", ">", "=", "<"}


def commands(text):
    """``(prog, words)`` of every command line of ours shown in ``text``: a code-block line (with
    the indented lines of options that continue it) or a code span that starts with
    ``cstr-cosim``, ``python -m cstr_cosim`` or ``python -m cosim``."""
    lines = []
    for block in code_blocks(text):
        for line in block.splitlines():
            if COMMAND.match(line):
                lines.append(line)
            elif lines and lines[-1] is not None and line.strip()[:1] in ("[", "-"):
                lines[-1] += " " + line.strip()
            else:
                lines.append(None)
    out = []
    for line in [x for x in lines if x is not None] + spans(text):
        m = COMMAND.match(line)
        if m:
            words = []
            for w in m.group(2).split():
                if w in STOP or w.startswith("#"):
                    break
                words.append(w)
            out.append((m.group(1), words))
    return out


def check_command(prog, words):
    """What is wrong with the command line ``prog words`` ('' when nothing)."""
    top, subs = PARSERS[prog]
    parser, command, skip = top, None, False
    for w in words:
        if skip:
            skip = False
            continue
        bare = w.strip("[]()")
        if bare.startswith("-") and len(bare) > 1:
            for opt in bare.split("/"):
                opt = opt.split("=")[0]
                action = parser._option_string_actions.get(opt) or top._option_string_actions.get(opt)
                if action is None:
                    return f"{prog} {command or ''}: no option {opt}"
                skip = action.nargs != 0 and "=" not in bare and not w.endswith("]")
            continue
        if command is None and re.fullmatch(r"[a-z][a-z-]*", bare):
            if bare not in subs:
                return f"{prog}: no command {bare!r} (commands: {', '.join(subs)})"
            command, parser = bare, subs[bare]
        elif command is None and bare not in ("...", ""):
            return f"{prog}: {w!r} where a command goes"
    return ""


@pytest.mark.parametrize("page", PAGES)
def test_every_command_shown_is_ours_with_options_it_has(page):
    shown = commands(TEXT[page])
    problems = [f"{p} {' '.join(w)}: {why}" for p, w in shown if (why := check_command(p, w))]
    assert not problems, f"{page}:\n" + "\n".join(problems)


def test_the_command_check_finds_what_is_not_there():
    assert check_command("cstr-cosim", ["run", "--fmi", "3", "case1"]) == ""
    assert check_command("cstr-cosim", ["--artifacts", "DIR", "run", "case1"]) == ""
    assert (
        check_command("python -m cosim", ["simulate", "X.fmu", "--rtol", "1e-6", "[--at-min-step", "warn|stop]"]) == ""
    )
    assert "no command 'runn'" in check_command("cstr-cosim", ["runn", "case1"])
    assert "no option --fmii" in check_command("cstr-cosim", ["run", "--fmii", "3"])
    assert "no option --worker" in check_command("python -m cosim", ["simulate", "--worker", "2"])
    shown = commands(
        "    python -m cosim simulate SYSTEM [--stop-time T]\n"
        "                        [--output-file F.csv] # a comment\n\ntext `cstr-cosim list`\n"
    )
    assert shown == [
        ("python -m cosim", ["simulate", "SYSTEM", "[--stop-time", "T]", "[--output-file", "F.csv]"]),
        ("cstr-cosim", ["list"]),
    ]


OURS = {opt for top, subs in PARSERS.values() for p in [top, *subs.values()] for opt in p._option_string_actions}
# options of other tools that the manual names alone in a span, with the tool they belong to
OTHERS = {
    "--algLoopSolver": "OMSimulator",
    "--noCsv": "ecos",
    "--parameterSet": "ecos",
    "-c": "pip",
    "-e": "pip",
    "-no-auto-input": "fmucontainer",
    "-sequential": "fmucontainer",
}


@pytest.mark.parametrize("page", PAGES)
def test_every_option_named_alone_is_an_option_of_ours(page):
    """A span that is an option alone (`--no-resume`, `--at-min-step stop`) names an option of
    `cstr-cosim` or `python -m cosim` (or of the other tool listed in OTHERS)."""
    alone = [s.split()[0].split("=")[0] for s in spans(TEXT[page]) if re.fullmatch(r"--?[a-zA-Z][\w-]*(?:[ =]\S+)?", s)]
    unknown = sorted({o for o in alone if o not in OURS and o not in OTHERS})
    assert not unknown, f"{page} names options no command has: {unknown}"


def test_the_fmu_build_module_has_the_options_shown():
    shown = [
        s
        for page in PAGES
        for s in spans(TEXT[page]) + code_blocks(TEXT[page])
        if "python -m cstr_cosim.fmu_build.build" in s
    ]
    assert shown
    help_text = subprocess.run(
        [sys.executable, "-m", "cstr_cosim.fmu_build.build", "--help"], capture_output=True, text=True, timeout=120
    ).stdout
    for s in shown:
        for opt in re.findall(r"(?<![\w-])(--[a-z][\w-]*)", s.split("python -m cstr_cosim.fmu_build.build", 1)[1]):
            assert opt in help_text, f"python -m cstr_cosim.fmu_build.build has no option {opt}"


# --- files of the repository ----------------------------------------------------------------

# generated (not in a checkout): what the commands write under artifacts/, beside the committed
COMMITTED_ARTIFACTS = ("artifacts/reference", "artifacts/figures", "artifacts/studies", "artifacts/report.md")
PATH = re.compile(r"(?<![\w./-])((?:\.ci|cosim|build_scripts|fmu_src|tests|docs|artifacts)/[\w.+/-]*)(?![<*{\[\w./+-])")
TOP_FILES = re.compile(
    r"(?<![\w./-])((?:README|ARCHITECTURE|CONTRIBUTING|CHANGELOG)\.md|pyproject\.toml|mkdocs\.yml|"
    r"MANIFEST\.in|LICENSE)(?![\w.])"
)


def named_files(text):
    """The repository paths ``text`` names (in code spans, code blocks and links), without the
    generated ones."""
    where = (
        " ".join(spans(text)) + " " + " ".join(code_blocks(text)) + " " + " ".join(re.findall(r"\]\(([^)#]+)", text))
    )
    out = set()
    for m in PATH.finditer(where):
        path = m.group(1).rstrip(".")
        if path.startswith("artifacts/") and not path.startswith(COMMITTED_ARTIFACTS):
            continue
        out.add(path)
    out |= {m.group(1) for m in TOP_FILES.finditer(where)}
    return out


@pytest.mark.parametrize("page", PAGES)
def test_every_file_named_exists(page):
    missing = sorted(p for p in named_files(TEXT[page]) if not (ROOT / p).exists())
    assert not missing, f"{page} names files that do not exist: {missing}"


def test_the_file_check_sees_a_file_that_is_not_there():
    named = named_files(
        "see `tests/test_nothing_here.py` and [x](docs/none.md), not `tests/hosts/run_<tool>.py`"
        " nor `artifacts/results/case1.csv`; `cosim/arguments.py`"
    )
    assert named == {"tests/test_nothing_here.py", "docs/none.md", "cosim/arguments.py"}


# --- Python names ---------------------------------------------------------------------------

NAME = re.compile(r"(?<![\w.-])((?:cosim|cstr_cosim|cstr_sfl)(?:\.[A-Za-z_]\w*)+)")
# named as what cannot be imported (each folder has one import name: tests/test_one_name.py)
REFUSED = {"cosim.cstr"}


def python_names(text):
    return {m.group(1) for s in spans(text) + code_blocks(text) for m in NAME.finditer(s)}


def resolve(name):
    """The object ``name`` (a dotted path: a module, then attributes) or an ImportError/AttributeError."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(name)


@pytest.mark.parametrize("page", PAGES)
def test_every_python_name_given_exists(page):
    problems = []
    for name in sorted(python_names(TEXT[page])):
        try:
            resolve(name)
        except (ImportError, AttributeError) as exc:
            if name not in REFUSED:
                problems.append(f"{name}: {exc}")
        else:
            if name in REFUSED:
                problems.append(f"{name} is said to be refused, but it imports")
    assert not problems, f"{page}:\n" + "\n".join(problems)


def test_the_name_check_sees_a_name_that_is_not_there():
    assert python_names("`cosim.simulate(x)`, `org.cstr-cosim.experiment`, `cosim.nothing_here`") == {
        "cosim.simulate",
        "cosim.nothing_here",
    }
    resolve("cosim.errors.ArchiveError")
    with pytest.raises(AttributeError):
        resolve("cosim.nothing_here")


def test_the_readme_is_an_entry():
    """At most 300 lines, with the two commands (what .ci/run runs) and a way to every page of
    the manual and to the top-level guides."""
    readme = TEXT["README.md"]
    assert len(readme.splitlines()) <= 300
    assert "\n## The two commands\n" in readme
    for page in PAGES:
        if page != "README.md":
            assert f"]({page})" in readme, f"the README does not link {page}"
    nav = (ROOT / "mkdocs.yml").read_text()
    assert sorted(re.findall(r": (\w+\.md)$", nav, re.M)) == sorted(p[5:] for p in PAGES if p.startswith("docs/"))
