"""Every code block of the README and of the docs site runs, and prints what the page shows.

Which blocks run (the rules are described for writers in ``docs/development.md``):

* a ```` ```python ```` block is run as a script, in a fresh temporary folder that looks like a
  checkout (the repository's packages and scripts are linked into it, ``docs/img`` is empty);
  where the page shows its output (the next ```` ``` ```` or ```` ```text ```` block, with at most
  one line of prose between them) the printed text must match it;
* a ```` ```console ```` block (or ```` ```bash ````/```` ```sh ```` with ``$ `` prompts) is run
  command by command in bash, in such a folder, with ``.venv/bin`` holding ``python`` and
  ``fence-patrol`` (wrappers around this interpreter and this checkout's code) and put first on
  ``PATH``; what a command prints (stdout and stderr together) must match the lines that follow
  it up to the next prompt;
* each block runs on its own; ``<!-- continue -->`` before a block first reruns the page's
  previous runnable block in the same folder (for an example that reads what the one before wrote);
* ``<!-- slow -->`` runs a block (one that trains or optimises for most of a minute) in the slow
  suite only (``pytest -m slow``), so that ``make test`` stays short;
* a block preceded by ``<!-- not-run -->`` is shown only; a ``bash``/``sh``/``console`` block
  without prompts must carry that marker, so that no shell example escapes the tests;
* ``<!-- output: approximate -->`` before a block (or before its output block) compares every
  number with a tolerance (``rel=`` and ``abs=`` override the defaults), for output that comes from
  a heuristic or a training run; without it numbers must match exactly (the output is a fact
  of the model, or of a seeded simulation, which repeats its draws for the same seed:
  docs/reliability.md);
* in expected output ``...`` matches any text (as doctest's ELLIPSIS), and a line holding only
  ``...`` matches any number of lines.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import subprocess
import sys
import types
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```[ \t]*\n", re.S | re.M)
MARKER = re.compile(r"<!--\s*(not-run|continue|slow|output:\s*approximate[^>]*?)\s*-->")
NUMBER = r"[-+]?(?:\d[\d,]*\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
SHELL = {"console", "bash", "sh", "shell"}
#: default tolerances of ``<!-- output: approximate -->``
REL_TOL = 0.05
ABS_TOL = 0.01
#: what a checkout holds that examples may use (linked into each example's folder)
CHECKOUT = ("analytic", "fence_env", "agents", "fence_patrol", "train.py", "benchmarks",
            "pyproject.toml", "Makefile", "tests")


@dataclass(frozen=True)
class Block:
    """One fenced block of a page."""

    page: str
    line: int
    lang: str
    body: str
    markers: tuple[str, ...]
    expected: str | None = None
    expected_markers: tuple[str, ...] = ()

    @property
    def ident(self) -> str:
        return f"{self.page}:{self.line}"

    @property
    def approximate(self) -> str | None:
        for marker in (*self.markers, *self.expected_markers):
            if marker.startswith("output"):
                return marker
        return None


def pages() -> list[Path]:
    """The README and every Markdown page of the site (the API pages hold no code)."""
    found = [ROOT / "README.md"]
    found += sorted(p for p in (ROOT / "docs").rglob("*.md") if "api" not in p.parts)
    return found


def parse(path: Path, root: Path = ROOT) -> list[Block]:
    """The fenced blocks of one page, with their markers and the output block they show."""
    text = path.read_text(encoding="utf-8")
    name = str(path.relative_to(root))
    raw = []
    previous_end = 0
    for match in FENCE.finditer(text):
        before = text[previous_end:match.start()]
        # markers count only in the prose right before the block (after the last blank-free run)
        tail = before.rstrip().rsplit("\n\n", 1)[-1]
        markers = tuple(m.group(1).strip() for m in MARKER.finditer(tail))
        line = text[: match.start()].count("\n") + 1
        raw.append((match.group(1), match.group(2), match.start(), match.end(), markers, line))
        previous_end = match.end()
    blocks = []
    used_as_output: set[int] = set()
    for i, (lang, body, _start, end, markers, line) in enumerate(raw):
        if i in used_as_output:
            continue
        expected = None
        expected_markers: tuple[str, ...] = ()
        if lang == "python" and i + 1 < len(raw):
            next_lang, next_body, next_start, _, next_markers, _ = raw[i + 1]
            between = MARKER.sub("", text[end:next_start]).strip()
            if next_lang in ("", "text") and len(between.splitlines()) <= 1:
                expected = next_body
                expected_markers = next_markers
                used_as_output.add(i + 1)
        blocks.append(Block(name, line, lang, body, markers, expected, expected_markers))
    return blocks


def runnable(blocks: list[Block]) -> list[Block]:
    return [b for b in blocks if b.lang in {"python", *SHELL} and "not-run" not in b.markers]


ALL_BLOCKS = [block for page in pages() for block in parse(page)]
RUNNABLE = runnable(ALL_BLOCKS)


# ---------------------------------------------------------------- comparing output


def _pattern(expected: str, approximate: bool) -> re.Pattern[str]:
    """A regex for the expected text: ``...`` is a wildcard, numbers are groups if approximate."""
    parts = []
    for line in expected.split("\n"):
        if line.strip() == "...":
            parts.append(("any_lines", ""))
            continue
        pieces = []
        for chunk_i, chunk in enumerate(line.split("...")):
            if chunk_i:
                pieces.append(".*?")
            if approximate:
                last = 0
                for number in re.finditer(NUMBER, chunk):
                    pieces.append(re.escape(chunk[last:number.start()]))
                    pieces.append(f"({NUMBER})")
                    last = number.end()
                pieces.append(re.escape(chunk[last:]))
            else:
                pieces.append(re.escape(chunk))
        parts.append(("line", "".join(pieces)))
    regex = ""
    for i, (kind, piece) in enumerate(parts):
        if kind == "any_lines":
            regex += r"(?:[^\n]*\n)*?" if i + 1 < len(parts) else r"(?:\n[^\n]*)*"
        else:
            regex += piece + (r"\n" if i + 1 < len(parts) else "")
    return re.compile(regex)


def _normalise(text: str) -> str:
    return "\n".join(line.rstrip() for line in text.strip("\n").split("\n")).strip("\n")


def _as_float(token: str) -> float:
    return float(token.replace(",", "").rstrip("%"))


def _tolerance(marker: str, name: str, default: float) -> float:
    found = re.search(rf"{name}=([\d.eE+-]+)", marker)
    return float(found.group(1)) if found else default


def check_output(actual: str, expected: str, marker: str | None, where: str) -> None:
    """Assert that ``actual`` is what the page shows (exactly, or by tolerance)."""
    actual, expected = _normalise(actual), _normalise(expected)
    approximate = marker is not None
    match = _pattern(expected, approximate).fullmatch(actual)
    assert match is not None, \
        f"{where} prints otherwise:\n--- shown\n{expected}\n--- printed\n{actual}"
    if not approximate:
        return
    rel = _tolerance(marker or "", "rel", REL_TOL)
    abs_ = _tolerance(marker or "", "abs", ABS_TOL)
    shown = [_as_float(m.group(0)) for m in re.finditer(NUMBER, expected.replace("...", " "))]
    printed = [_as_float(g) for g in match.groups()]
    for want, got in zip(shown, printed, strict=True):
        assert math.isclose(got, want, rel_tol=rel, abs_tol=abs_), \
            f"{where}: {got} is not within rel={rel}, abs={abs_} of the shown {want}"


# ---------------------------------------------------------------- running


def checkout(tmp: Path) -> dict[str, str]:
    """Make ``tmp`` look like a checkout with a venv; return the environment to run in."""
    for name in CHECKOUT:
        if (ROOT / name).exists():
            (tmp / name).symlink_to(ROOT / name)
    (tmp / "docs" / "img").mkdir(parents=True)
    bin_dir = tmp / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    python = bin_dir / "python"
    python.write_text(f'#!/bin/sh\nexec {shlex.quote(sys.executable)} "$@"\n')
    cli = "fence_patrol.cli" if (ROOT / "fence_patrol" / "cli.py").exists() else "analytic.cli"
    script = bin_dir / "fence-patrol"
    script.write_text(
        f'#!/bin/sh\nexec {shlex.quote(sys.executable)} -c '
        f'"import sys; from {cli} import main; sys.exit(main())" "$@"\n')
    for path in (python, script):
        path.chmod(0o755)
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg", COLUMNS="100",
               PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop("FORCE_COLOR", None)
    return env


def commands(body: str) -> list[tuple[str, str]]:
    """Split a console block into (command, shown output) pairs; handles ``\\`` and heredocs."""
    pairs: list[tuple[str, list[str]]] = []
    lines = body.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("$ "):
            command = [line[2:]]
            while command[-1].endswith("\\") and i + 1 < len(lines):
                i += 1
                command.append(lines[i])
            heredoc = re.search(r"<<-?\s*'?\"?(\w+)'?\"?", command[0])
            if heredoc:
                tag = heredoc.group(1)
                while i + 1 < len(lines):
                    i += 1
                    command.append(lines[i])
                    if lines[i].strip() == tag:
                        break
            pairs.append(("\n".join(command), []))
        elif pairs:
            pairs[-1][1].append(line)
        i += 1
    return [(command, "\n".join(out)) for command, out in pairs]


def test_pages_have_examples() -> None:
    assert len(pages()) >= 8
    assert len(RUNNABLE) >= 30


def test_shell_blocks_have_prompts_or_are_marked() -> None:
    """A shell example without ``$`` prompts would not be run: it must say so."""
    loose = [b.ident for b in ALL_BLOCKS if b.lang in SHELL and "not-run" not in b.markers
             and not commands(b.body)]
    assert not loose, f"shell blocks with no '$ ' prompt and no <!-- not-run --> marker: {loose}"


def test_comparison_rules() -> None:
    """The comparison itself can fail: exact numbers, tolerances and wildcards."""
    check_output("a 0.5000\nb\n", "a 0.5000\nb", None, "x")
    with pytest.raises(AssertionError):
        check_output("a 0.5001", "a 0.5000", None, "x")
    check_output("a 0.51 [0.50]", "a 0.50 [0.50]", "output: approximate", "x")
    with pytest.raises(AssertionError):
        check_output("a 0.70", "a 0.50", "output: approximate", "x")
    check_output("a 0.70", "a 0.50", "output: approximate abs=0.3", "x")
    check_output("head\n1\n2\ntail", "head\n...\ntail", None, "x")
    check_output("took 3.2 s", "took ... s", None, "x")
    with pytest.raises(AssertionError):
        check_output("head\ntail\nmore", "head\n...\nnothing", None, "x")


def test_markers_are_parsed(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("text\n\n<!-- not-run -->\n```bash\nmake run\n```\n\n"
                    "```python\nprint(1)\n```\n\n<!-- output: approximate rel=0.1 -->\n"
                    "```\n1\n```\n", encoding="utf-8")
    blocks = parse(page, tmp_path)
    assert blocks[0].markers == ("not-run",)
    assert blocks[1].expected == "1\n"
    assert blocks[1].approximate == "output: approximate rel=0.1"
    assert runnable(blocks) == [blocks[1]]


def chain(block: Block) -> list[Block]:
    """The blocks to run before ``block``: its page's previous ones while it says ``continue``."""
    same_page = [b for b in RUNNABLE if b.page == block.page]
    i = same_page.index(block)
    before: list[Block] = []
    while "continue" in same_page[i].markers and i > 0:
        i -= 1
        before.insert(0, same_page[i])
    return before


class _Links(HTMLParser):
    """The ``href`` and ``src`` attributes of one HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.targets: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.targets += [value for name, value in attrs if name in ("href", "src") and value]


def broken_site_links(site: Path) -> list[str]:
    """Internal links of a built site that do not open a file when the site is read from disk.

    Every ``href``/``src`` of every HTML page that is not external (a scheme such as https:,
    mailto:, data:) nor a fragment of the same page must resolve, relative to its page, to a
    file inside ``site``: a folder (what ``use_directory_urls`` links to) opens as a folder
    listing under ``file://``, and a root-relative ``/x`` would point at the disk's root.
    The one page left out is ``404.html``, which no link leads to.
    """
    broken = []
    root = site.resolve()
    for page in sorted(site.rglob("*.html")):
        if page.relative_to(site) == Path("404.html"):
            continue  # a web server's error page, for any depth: root-relative on purpose
        parser = _Links()
        parser.feed(page.read_text(encoding="utf-8"))
        for target in parser.targets:
            parts = urlsplit(target)
            if parts.scheme or parts.netloc or not parts.path:
                continue  # external, or a fragment / query of this page
            where = f"{page.relative_to(site)}: {target}"
            if parts.path.startswith("/"):
                broken.append(where)
                continue
            resolved = (page.parent / unquote(parts.path)).resolve()
            if not resolved.is_relative_to(root) or not resolved.is_file():
                broken.append(where)
    return broken


def test_broken_site_links_finds_folder_and_missing_targets(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "index.html").write_text("<p>sub</p>", encoding="utf-8")
    (tmp_path / "a.html").write_text("<p>a</p>", encoding="utf-8")
    (tmp_path / "404.html").write_text('<a href="/index.html">home</a>', encoding="utf-8")
    (tmp_path / "index.html").write_text(
        '<a href="a.html#top">ok</a><a href="#x">ok</a><a href="https://x.org/">ok</a>'
        '<img src="a.html?v=1"><a href="sub/">folder</a><a href="gone.html">missing</a>'
        '<a href="/a.html">root</a><script src="../outside.js"></script>', encoding="utf-8")
    assert broken_site_links(tmp_path) == [
        "index.html: sub/", "index.html: gone.html", "index.html: /a.html",
        "index.html: ../outside.js"]


def test_mkdocs_builds_strict_and_works_from_disk(tmp_path: Path) -> None:
    """The site builds with warnings as errors (links, nav, docstrings), as `make docs` does,
    and works read from disk, as the README says to open it: every internal link of every page
    opens a file, and search has what it needs (one build for all: it takes most of a minute).
    Looked at once in a real browser (headless Chromium, file://): pages styled, links open
    pages, a search finds results."""
    site = tmp_path / "site"
    # no --quiet: it hides the warnings that strict mode counts, so a broken build passed
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                           "--site-dir", str(site)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))
    log = done.stdout + done.stderr
    assert done.returncode == 0, log[-3000:]
    warnings = [line for line in log.splitlines()
                if re.search(r"\b(?:WARNING|ERROR)\s+-", line) or "Aborted" in line]
    assert not warnings, warnings[:20]
    assert (site / "model.html").is_file()
    assert (site / "api" / "analytic.html").is_file()
    assert len(list(site.rglob("*.html"))) > 20
    broken = broken_site_links(site)
    assert not broken, broken[:20]
    # search from disk: the index inlined as a script, the worker shim served from the site
    # itself (a script from the network would fail offline)
    assert (site / "search" / "search_index.js").is_file()
    index = (site / "index.html").read_text(encoding="utf-8")
    assert '<script src="assets/iframe-worker/shim.js">' in index
    assert not re.search(r"<script[^>]+src=\"(?:https?:)?//", index)


@pytest.mark.parametrize("block", [
    pytest.param(b, marks=pytest.mark.slow) if "slow" in b.markers else b for b in RUNNABLE],
    ids=[b.ident for b in RUNNABLE])
def test_example(block: Block, tmp_path: Path) -> None:
    env = checkout(tmp_path)
    for earlier in chain(block):
        run_block(earlier, tmp_path, env, check=False)
    run_block(block, tmp_path, env, check=True)


def run_block(block: Block, tmp_path: Path, env: dict[str, str], check: bool) -> None:
    """Run one block in ``tmp_path``; with ``check``, compare what it prints with the page."""
    if block.lang == "python":
        done = subprocess.run([sys.executable, "-c", block.body], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{block.ident} failed:\n{done.stderr[-3000:]}"
        if check and block.expected is not None:
            check_output(done.stdout, block.expected, block.approximate, block.ident)
        return
    for command, shown in commands(block.body):
        done = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=600)
        where = f"{block.ident} `{command.splitlines()[0]}`"
        if "echo \"exit $?\"" not in command and "|| " not in command:
            assert done.returncode == 0, f"{where} failed:\n{done.stdout[-3000:]}"
        if check:
            check_output(done.stdout, shown, block.approximate, where)


def test_tutorial_shows_the_rows_it_names() -> None:
    """A table row the tutorial names (```name` row``) is in the output its commands print
    (issue 21: it named an `optimum` row its command did not print)."""
    page = ROOT / "docs" / "tutorial.md"
    named = re.findall(r"`([^`]+)` row", page.read_text(encoding="utf-8"))
    assert named
    shown = "\n".join(b.body for b in parse(page) if b.lang in SHELL)
    shown += "\n".join(b.expected or "" for b in parse(page))
    missing = [name for name in named if f"| {name} |" not in shown]
    assert not missing, missing


def test_nothing_refers_outside_the_repository() -> None:
    """The model lives in docs/model.md: no tracked file points at a workspace copy of it."""
    forbidden = ("MODEL" + ".md", "../" + "shared", "shared" + " folder")
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    offenders = []
    for name in listed.stdout.split():
        path = ROOT / name
        if not path.is_file() or path.suffix in {".png", ".zip", ".safetensors"}:
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        offenders += [f"{name}: {word}" for word in forbidden if word in text]
    assert not offenders, offenders


def test_readme_links_exist() -> None:
    """The README's relative links (into docs/, LICENSE, CHANGELOG) point at files."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text)
    assert targets
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert not missing, missing
    assert len(text.splitlines()) <= 250


# ---------------------------------------------------------------- the generated CLI reference


def _cli_reference_hook() -> types.ModuleType:
    """The MkDocs hook that renders docs/cli.md's reference (a file of tools/, not a package)."""
    import importlib.util

    path = ROOT / "tools" / "mkdocs_cli_reference.py"
    spec = importlib.util.spec_from_file_location("mkdocs_cli_reference", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_cli_reference_names_every_flag_of_every_parser() -> None:
    """The reference the site build generates holds, in each command's section, every option
    string of that command's live parser (train.py's and every fence-patrol subcommand's)."""
    from fence_patrol.cli import COMMANDS

    hook = _cli_reference_hook()
    assert hook.MARKER in (ROOT / "docs" / hook.PAGE).read_text(encoding="utf-8")
    found = hook.commands()
    names = [command.name for command in found]
    assert names[0] == "train.py"
    assert {f"fence-patrol {name}" for name in COMMANDS} <= set(names)
    text = hook.render(found)
    sections = dict(zip(names, re.split(r"^### `[^`]+`.*$", text, flags=re.M)[1:], strict=True))
    missing = []
    for command in found:
        options = hook.flags(command.parser)
        assert "--help" in options
        missing += [f"{command.name} {option}" for option in options
                    if not re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])",
                                     sections[command.name])]
    assert not missing, missing
    # the check can fail: a flag of one command is not found in another's section
    assert not re.search(r"(?<![\w-])--total-timesteps(?![\w-])", sections["fence-patrol ppd"])


def test_cli_reference_lists_suppressed_flags() -> None:
    """A flag whose help is suppressed (a deprecated alias) still appears in the reference."""
    import argparse

    hook = _cli_reference_hook()
    parser = argparse.ArgumentParser(prog="demo")
    parser.add_argument("--new-name", help="the flag")
    parser.add_argument("--old-name", dest="new_name", help=argparse.SUPPRESS)
    text = hook.render([hook.Command("demo", parser)])
    assert hook.hidden_flags(parser) == ["--old-name"]
    assert "--new-name" in text and "`--old-name`" in text


# ---------------------------------------------------------------- guides and results pages

#: the most lines a page of the site may have: a guide longer than this is split, and its
#: measurements go to a results page (docs/results/, one page per topic)
MAX_PAGE_LINES = 400
#: how a table of a results page is dated: the line after it names the day of its numbers
DATED = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def test_pages_are_at_most_max_lines() -> None:
    """No page of the site (guides and results pages alike) is longer than MAX_PAGE_LINES."""
    long = [f"{page.relative_to(ROOT)}: {length} lines" for page in pages()[1:]
            if (length := len(page.read_text(encoding="utf-8").splitlines())) > MAX_PAGE_LINES]
    assert not long, long


def undocumented_tables(path: Path, root: Path = ROOT) -> list[str]:
    """The tables of a results page that lack their provenance: a command block (console,
    bash/sh or python) in the same ``##`` section, and a date within three lines after them."""
    lines = path.read_text(encoding="utf-8").split("\n")
    blocks = [b for b in parse(path, root) if b.lang in {"python", *SHELL}]
    fenced, inside = set(), False
    for number, line in enumerate(lines, 1):
        if line.startswith("```"):
            inside = not inside
            fenced.add(number)
        elif inside:
            fenced.add(number)
    sections = [n for n, line in enumerate(lines, 1) if line.startswith("## ") and n not in fenced]
    problems = []
    number = 1
    while number < len(lines):
        line = lines[number - 1]
        if (number not in fenced and line.startswith("|")
                and re.match(r"^\|[\s:|-]+\|$", lines[number])):
            end = number
            while end < len(lines) and lines[end].startswith("|"):
                end += 1
            start = max([s for s in sections if s < number], default=1)
            stop = min([s for s in sections if s > number], default=len(lines) + 1)
            if not any(start <= block.line < stop for block in blocks):
                problems.append(f"{path.name}:{number}: no command block in its section")
            if not DATED.search("\n".join(lines[end:end + 3])):
                problems.append(f"{path.name}:{number}: no date after it")
            number = end + 1
            continue
        number += 1
    return problems


def test_results_tables_have_their_command_and_date() -> None:
    """Every table of a results page has the command that produced it and its date."""
    results = sorted((ROOT / "docs" / "results").glob("*.md"))
    assert len(results) >= 4
    problems = [problem for page in results for problem in undocumented_tables(page)]
    assert not problems, problems


def test_undocumented_tables_finds_missing_command_and_date(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("# R\n\n## A\n\n<!-- not-run -->\n```console\n$ train.py\n```\n\n"
                    "| a | b |\n|---|---|\n| 1 | 2 |\n\n*2026-12-25*\n\n"
                    "## B\n\n| a | b |\n|---|---|\n| 1 | 2 |\n", encoding="utf-8")
    assert undocumented_tables(page, tmp_path) == [
        "page.md:18: no command block in its section", "page.md:18: no date after it"]
