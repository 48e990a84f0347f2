"""Issue 14: the README's Python snippets run as printed (from a folder holding what
`cstr-cosim build` writes), and its figures are the ones the code prints."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def python_snippets(text):
    """The README's indented code blocks that are Python (they start with an import)."""
    blocks, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("    ") or (current and not line.strip()):
            current.append(line[4:])
            continue
        if current:
            blocks.append("\n".join(current).strip("\n") + "\n")
        current = []
    return [b for b in blocks if re.match(r"(import|from) \w", b)]


SNIPPETS = python_snippets(README)


def test_the_readme_has_its_python_snippets():
    assert len(SNIPPETS) >= 2
    assert any("simulate_fmu" in s for s in SNIPPETS) and any("cosim.simulate" in s for s in SNIPPETS)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    proc = subprocess.run([sys.executable, "-m", "cstr_cosim", "--artifacts", str(folder / "artifacts"), "build"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return folder


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_readme_snippet_runs_as_printed(built, index):
    proc = subprocess.run([sys.executable, "-c", SNIPPETS[index]], cwd=built, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"snippet {index}:\n{SNIPPETS[index]}\n{proc.stderr}"


def test_the_printed_comment_of_the_master_snippet_is_what_it_prints(built):
    snippet = next(s for s in SNIPPETS if "print(res.status, res.message)" in s)
    promised = re.search(r"print\(res.status, res.message\)\s+# (.*)", snippet).group(1).strip()
    code = snippet.split("print(res.status, res.message)")[0] + "print(res.status, res.message)\n"
    proc = subprocess.run([sys.executable, "-c", code], cwd=built, capture_output=True, text=True, timeout=600)
    assert proc.stdout.strip().replace(" ", "") == promised.replace(",", "").replace(" ", "")
