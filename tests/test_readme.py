"""The README and the docs: their code examples run as written, the results fit one
screen and each figure names a command that exists, links resolve inside the
repository, and the shipped policy folder holds no notebook."""

import glob
import importlib.util
import os
import re
import shlex

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")
README = os.path.join(ROOT, "README.md")
DOCS = sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
PAGES = [README, *DOCS, os.path.join(ROOT, "eval", "README.md"),
         os.path.join(ROOT, "jaxpole", "policies", "README.md")]
RESULTS_MAX_LINES = 60  # one screen
POLICY_FILE_MAX_BYTES = 10_000  # besides the weights


def _read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def _section(text, title):
    """The lines of the ``## title`` section, heading included, to the next ``## ``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line == f"## {title}")
    end = next((i for i in range(start + 1, len(lines))
                if lines[i].startswith("## ")), len(lines))
    return lines[start:end]


def _table_rows(lines):
    """The body rows of the first markdown table in ``lines``, as lists of cells."""
    rows = [line for line in lines if line.startswith("|")]
    return [[c.strip() for c in row.strip("|").split("|")] for row in rows[2:]]


@pytest.mark.parametrize("path", [README, *DOCS],
                         ids=lambda p: os.path.relpath(p, ROOT))
def test_python_examples_run(path):
    blocks = re.findall(r"```python\n(.*?)```", _read(path), re.S)
    if path == README:
        assert blocks, "README has no python example"
    for block in blocks:
        exec(compile(block, os.path.basename(path), "exec"), {})


def test_results_fit_one_screen_and_each_figure_names_a_command():
    results = _section(_read(README), "Results")
    assert len(results) <= RESULTS_MAX_LINES, (
        f"the README's results run {len(results)} lines, at most {RESULTS_MAX_LINES}")
    rows = _table_rows(results)
    assert len(rows) >= 10
    header = [c.strip() for c in
              next(line for line in results if line.startswith("|")).strip("|")
              .split("|")]
    assert header == ["what", "figure", "95 % interval", "command"]
    for what, figure, interval, command in rows:
        assert figure and what, (what, figure)
        assert _runnable(command), f"{what!r} names no command"
        # a rate lies inside its interval
        p = re.match(r"(\d+(?:\.\d+)?) %", figure)
        ci = re.match(r"(\d+(?:\.\d+)?)-(\d+(?:\.\d+)?)", interval)
        if p and ci and "of 5" not in interval:
            assert float(ci[1]) <= float(p[1]) <= float(ci[2]), (what, figure, interval)


def _runnable(cell):
    """The commands quoted in a table cell: `make ...`, `jaxpole ...`, `python ...`."""
    return [c for c in re.findall(r"`([^`]+)`", cell)
            if c.split()[0] in ("make", "jaxpole", "python")]


def _commands():
    rows = _table_rows(_section(_read(README), "Results"))
    return sorted({c for row in rows for c in _runnable(row[3])})


def test_every_results_command_exists():
    from jaxpole.cli import build_parser

    makefile = _read(os.path.join(ROOT, "Makefile"))
    for command in _commands():
        words = shlex.split(command)
        if words[0] == "make":
            assert re.search(rf"^{words[1]}:", makefile, re.M), command
        elif words[0] == "jaxpole":
            try:
                build_parser().parse_args(words[1:])
            except (SystemExit, ValueError) as err:
                raise AssertionError(f"{command!r} does not parse: {err}") from err
        elif words[:2] == ["python", "-m"]:
            assert importlib.util.find_spec(words[2]) is not None, command
        else:
            assert os.path.isfile(os.path.join(ROOT, words[1])), command


@pytest.mark.parametrize("path", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_links_resolve_inside_the_repository(path):
    text = _read(path)
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        full = os.path.normpath(os.path.join(os.path.dirname(path), target))
        assert os.path.exists(full), f"{os.path.relpath(path, ROOT)} links {target}"
        assert os.path.commonpath([full, os.path.normpath(ROOT)]) == \
            os.path.normpath(ROOT), target
    assert "../shared" not in text and "DESIGN.md" not in text


def test_the_policy_folder_holds_weights_metadata_and_a_short_readme():
    folder = os.path.join(ROOT, "jaxpole", "policies")
    for name in os.listdir(folder):
        if name.endswith(".npz"):
            continue
        size = os.path.getsize(os.path.join(folder, name))
        assert size <= POLICY_FILE_MAX_BYTES, f"jaxpole/policies/{name}: {size} bytes"
