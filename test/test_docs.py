"""The documentation against what it documents: generated pages, pointers, words, the Sphinx build."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from flexjoint_ros.app.clireference import cli_markdown
from flexjoint_ros.parameters.reference import format_value, parameters_markdown
from flexjoint_ros.parameters.schema import NODE_PARAMS, UNITLESS, UNITS

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
USER_TEXT = [ROOT / "README.md", *(p for p in PAGES if "_build" not in p.parts)]
FENCE = re.compile(r"^\s*(```|~~~)")


def _tracked_text_files() -> list[Path]:
    """The files a pointer may sit in: the package, its tests, tools, config and docs."""
    out = git_files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.split()
    if not git_files:  # not a git checkout (an sdist): every file of the kinds below
        out = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file() and ".venv" not in p.parts]
    keep = (".py", ".md", ".yaml", ".yml", ".json", ".xml", ".cfg", ".toml")
    return [ROOT / f for f in out if f.endswith(keep) and (ROOT / f).is_file()]


def slug(title: str) -> str:
    """A heading's anchor as GitHub and MyST (myst_heading_anchors) write it."""
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def _outside_code(text: str) -> list[str]:
    """The lines of a Markdown text outside its fenced code blocks."""
    keep, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
        elif not fenced:
            keep.append(line)
    return keep


def headings(path: Path) -> list[str]:
    """The Markdown headings of a page, outside code blocks."""
    lines = _outside_code(path.read_text(encoding="utf-8"))
    return [m.group(1) for line in lines if (m := re.match(r"^#{1,6}\s+(.+?)\s*#*\s*$", line))]


def _target_problem(path: Path, anchor: str | None) -> str | None:
    """Why a pointer to ``path#anchor`` leads nowhere (None: it leads somewhere)."""
    if not path.exists():
        return f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path} does not exist"
    if anchor and path.suffix == ".md" and anchor not in {slug(t) for t in headings(path)}:
        return f"{path.relative_to(ROOT)} has no heading #{anchor}"
    return None


def test_the_slug_is_githubs_for_headings_with_code_and_punctuation():
    assert slug("Late messages and the velocity source") == "late-messages-and-the-velocity-source"
    assert slug("`flexjoint plot`: figures, a summary") == "flexjoint-plot-figures-a-summary"
    assert slug("Real time on two cores") == "real-time-on-two-cores"


def test_the_checked_in_parameter_reference_is_the_schemas():
    page = DOCS / "reference" / "parameters.md"
    assert page.read_text(encoding="utf-8") == parameters_markdown(), (
        "docs/reference/parameters.md is out of date: python tools/docs_reference.py"
    )


def test_the_checked_in_command_line_reference_is_the_parsers():
    page = DOCS / "reference" / "cli.md"
    assert page.read_text(encoding="utf-8") == cli_markdown(), (
        "docs/reference/cli.md is out of date: python tools/docs_reference.py"
    )


def test_the_parameter_reference_has_a_row_per_parameter_with_its_default_and_range():
    """Read back from the page as a user reads it, not from the renderer: one row per (node, name)."""
    text = (DOCS / "reference" / "parameters.md").read_text(encoding="utf-8")
    sections = dict(re.findall(r"^## (\w+)\n(.*?)(?=^## |\Z)", text, re.M | re.S))
    assert sorted(sections) == sorted(NODE_PARAMS)
    for node, specs in NODE_PARAMS.items():
        rows = [r for r in sections[node].splitlines() if r.startswith("| `")]
        assert len(rows) == len(specs), node
        for spec, row in zip(specs, rows):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]
            assert cells[0] == f"`{spec.name}`"
            assert cells[1] == spec.type_name
            assert cells[2] == f"`{format_value(spec.default)}`"
            if spec.range is not None:
                lo, hi = (float(v) for v in cells[3].split(" to "))
                assert (lo, hi) == pytest.approx(spec.range, rel=1e-5)
            assert cells[5] == ("read-only" if spec.read_only else "live")


def test_every_numeric_parameter_has_its_unit_written_down_or_is_declared_unitless():
    numeric = {
        p.name
        for specs in NODE_PARAMS.values()
        for p in specs
        if p.type_name in ("integer", "double", "integer array", "double array")
    }
    assert sorted(numeric - set(UNITS) - UNITLESS) == [], "add a unit to schema.UNITS or the name to UNITLESS"
    assert sorted((set(UNITS) | UNITLESS) - numeric) == [], "schema.UNITS / UNITLESS name parameters no node has"
    assert not set(UNITS) & UNITLESS


def test_the_api_reference_covers_every_module_of_the_four_lower_layers():
    text = (DOCS / "reference" / "api.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\.\. automodule:: (\S+)$", text, re.M))
    modules = {
        f"flexjoint_ros.{p.parent.name}.{p.stem}"
        for layer in ("core", "parameters", "runtime", "io")
        for p in (ROOT / "flexjoint_ros" / layer).glob("*.py")
        if p.stem != "__init__"
    }
    assert sorted(modules - listed) == []
    assert sorted(listed - modules) == []


def test_every_pointer_to_a_page_or_a_section_leads_somewhere():
    """``docs/x.md``, ``docs/x.md#section`` and ``(README: Section)`` in any tracked file, and every
    relative Markdown link in the README and docs/, name a page (and a heading) that exists."""
    problems = []
    for f in _tracked_text_files():
        if f == Path(__file__):
            continue
        text = f.read_text(encoding="utf-8", errors="replace")
        where = f.relative_to(ROOT)
        for m in re.finditer(r"(?<![\w/.])(docs/[\w./-]+\.md)(?:#([\w-]+))?", text):
            if why := _target_problem(ROOT / m.group(1), m.group(2)):
                problems.append(f"{where}: {m.group(0)}: {why}")
        for m in re.finditer(r"\((README|docs/[\w./-]+\.md): ([^)]+?)\)", text):
            page = ROOT / ("README.md" if m.group(1) == "README" else m.group(1))
            if page.exists() and m.group(2).strip().lower() not in {t.lower() for t in headings(page)}:
                problems.append(f"{where}: {m.group(0)}: no heading {m.group(2)!r} in {m.group(1)}")
        if f.suffix == ".md":
            fenced_free = "\n".join(_outside_code(text))
            for m in re.finditer(r"\]\(([^)\s]+)\)", fenced_free):
                target = m.group(1)
                if re.match(r"^[a-z]+:", target):
                    continue  # http:, https:, mailto:
                path_part, _, anchor = target.partition("#")
                path = (f.parent / path_part).resolve() if path_part else f
                if why := _target_problem(path, anchor or None):
                    problems.append(f"{where}: ]({target}): {why}")
    assert problems == []


@pytest.mark.parametrize(
    "pattern",
    [
        r"\bsessions?\b",
        r"\bissues? \d+",
        r"\.\./shared",
        r"\bfinal main\b",
        r"\bI (measured|built|wrote|found)\b",
    ],
)
def test_the_readme_and_docs_speak_of_the_product_not_of_who_worked_on_it(pattern):
    found = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()[:80]}"
        for p in USER_TEXT
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if re.search(pattern, line, re.I)
    ]
    assert found == []


def test_the_readmes_first_screen_has_the_two_commands_and_what_it_needs():
    first = "\n".join((ROOT / "README.md").read_text(encoding="utf-8").splitlines()[:40])
    assert "python3 dev.py run" in first
    assert "python3 dev.py test" in first
    assert "python3" in first and "package index" in first


@pytest.mark.slow
def test_the_docs_build_with_sphinx_and_no_warnings(tmp_path):
    pytest.importorskip("sphinx", reason="sphinx is in the test extra (pip install -e .[test])")
    pytest.importorskip("myst_parser", reason="myst-parser is in the test extra (pip install -e .[test])")
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-E", "-q", "-b", "html", str(DOCS), str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    assert (tmp_path / "reference" / "parameters.html").exists()
    assert "velocity_source" in (tmp_path / "reference" / "parameters.html").read_text(encoding="utf-8")


def test_the_colcon_guide_lists_every_argument_of_the_launch_file():
    """Read from the launch file's ARGUMENTS table without importing ros2/launch (not on the index)."""
    import ast

    tree = ast.parse((ROOT / "launch" / "flexjoint.launch.py").read_text(encoding="utf-8"))
    table = next(
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "ARGUMENTS" for t in n.targets)
    )
    assert isinstance(table, ast.Dict)
    names = {k.value for k in table.keys if isinstance(k, ast.Constant)}
    guide = (DOCS / "how-to" / "colcon.md").read_text(encoding="utf-8")
    listed = guide[guide.index("lists its arguments:") : guide.index("It starts the `loop` process")]
    assert set(re.findall(r"`(\w+)`", listed)) - {"hardware", "sim"} == names


BLOCK = re.compile(r"<!-- begin (\S+): generated by (.+?); do not edit by hand -->(.*?)<!-- end (\S+) -->", re.S)


def test_each_generated_block_of_the_docs_names_a_benchmark_that_exists_and_closes():
    """A block a benchmark writes (benchmarks/docblock.py) names the command that regenerates it, a
    script of the repository, and ends where its own name says."""
    found = []
    for page in USER_TEXT:
        text = page.read_text(encoding="utf-8")
        assert text.count("<!-- begin ") == text.count("<!-- end "), page
        for name, command, body, end in BLOCK.findall(text):
            assert end == name, (page, name)
            script = command.split()[1]
            assert (ROOT / script).is_file(), (page, command)
            assert f"`{command}`" in body and "```" in body, (page, name)
            found.append(name)
    faults = (DOCS / "reference" / "faults.md").read_text(encoding="utf-8")
    assert "harness" in found and any(n.startswith("real-") for n in found), found
    assert faults.index("## Measured") < faults.index("<!-- begin harness")


def test_a_benchmark_block_is_replaced_in_place_and_appended_where_it_is_missing(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from docblock import write_block
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    page = tmp_path / "page.md"
    page.write_text("# Page\n\ntext before\n", encoding="utf-8")
    write_block(page, "one", "python benchmarks/x.py", "```\nfirst\n```")
    write_block(page, "two", "python benchmarks/y.py", "```\nother\n```")
    page.write_text(page.read_text(encoding="utf-8") + "\ntext after\n", encoding="utf-8")
    write_block(page, "one", "python benchmarks/x.py", "```\nsecond\n```")
    text = page.read_text(encoding="utf-8")
    assert text.startswith("# Page\n\ntext before\n") and text.endswith("\ntext after\n")
    assert "first" not in text and text.count("second") == 1 and text.count("other") == 1
    assert text.index("second") < text.index("other")  # in place, not appended again
    assert [m[0] for m in BLOCK.findall(text)] == ["one", "two"]


def test_what_a_benchmark_prints_is_what_its_block_holds(tmp_path, capsys, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from docblock import Tee, write_lines
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    with Tee() as lines:
        print("first line")
        print("second", end="")
        print(" line, in two writes")
        print("last, unfinished", end="")
    assert capsys.readouterr().out == "first line\nsecond line, in two writes\nlast, unfinished"  # passed on
    assert lines == ["first line", "second line, in two writes", "last, unfinished"]
    page = tmp_path / "page.md"
    page.write_text("# Page\n", encoding="utf-8")
    monkeypatch.setattr(sys, "argv", ["benchmarks/bench_x.py", "--runs", "2"])
    write_lines("x", lines, page=page)
    found = BLOCK.findall(page.read_text(encoding="utf-8"))
    assert found and found[0][0] == "x" and "python benchmarks/bench_x.py --runs 2" in page.read_text()
    assert "```\nfirst line\nsecond line, in two writes\nlast, unfinished\n```" in page.read_text()
