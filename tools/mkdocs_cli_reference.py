"""MkDocs hook: the command-line reference of docs/cli.md, rendered from the live parsers.

The page holds a marker line, ``<!-- cli-reference -->``; at build time it becomes one section
per command with what its ``--help`` prints: ``train.py`` and every subcommand of
``fence-patrol`` (walked recursively through argparse's sub-parsers). Nothing is copied by hand,
so a flag added, renamed or deprecated in the code appears on the site at the next build.
Flags whose help is suppressed (``argparse.SUPPRESS``: deprecated aliases kept for old command
lines) are listed under their command's block, so that the reference names every flag a parser
accepts. ``tests/test_docs.py`` checks exactly that.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the line of docs/cli.md that the generated reference replaces
MARKER = "<!-- cli-reference -->"
#: the page that holds the marker (relative to docs/)
PAGE = "cli.md"
#: the width the help is wrapped at (argparse reads COLUMNS), the docs tests' width too
WIDTH = 100
ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Command:
    """One command line of the reference: its name as typed and its parser."""

    name: str
    parser: argparse.ArgumentParser


@contextlib.contextmanager
def _columns(width: int) -> Iterator[None]:
    """COLUMNS set to ``width`` for the duration (argparse wraps to it), then restored."""
    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = before


def _on_path() -> None:
    # the hook runs inside mkdocs, whose sys.path need not hold the checkout
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


def _subcommands(name: str, parser: argparse.ArgumentParser) -> list[Command]:
    """``parser`` and, depth first in their listed order, the parsers of its subcommands."""
    found = [Command(name, parser)]
    seen: set[int] = set()
    for action in parser._actions:  # argparse has no public walk of its sub-parsers
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                if id(sub) in seen:  # an alias of a subcommand already listed
                    continue
                seen.add(id(sub))
                found += _subcommands(f"{name} {sub_name}", sub)
    return found


def _captured_parser(main: Callable[[list[str]], object]) -> argparse.ArgumentParser:
    """The parser that ``main(["--help"])`` prints the help of (caught as it prints).

    ``train.py`` builds its parser inside its ``main``; asking it for ``--help`` and keeping
    the parser that answers reads whatever parser the script uses today, by whatever module
    builds it.
    """
    caught: list[argparse.ArgumentParser] = []
    original = argparse.ArgumentParser.print_help

    def keep(self: argparse.ArgumentParser, file: Any = None) -> None:
        caught.append(self)

    argparse.ArgumentParser.print_help = keep  # type: ignore[method-assign]
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
            main(["--help"])
    finally:
        argparse.ArgumentParser.print_help = original  # type: ignore[method-assign]
    if not caught:
        raise RuntimeError("train.py's main printed no help for --help")
    return caught[0]


def _train_script_main() -> Callable[[list[str]], object]:
    """``main`` of the checkout's ``train.py`` (a script, not an installed module)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_train_script", ROOT / "train.py")
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot load {ROOT / 'train.py'}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    main: Callable[[list[str]], object] = module.main
    return main


def commands() -> list[Command]:
    """Every command of the reference: ``train.py``, then ``fence-patrol`` and its subcommands."""
    _on_path()
    from fence_patrol.cli import PROG, build_parser

    with _columns(WIDTH):
        train = Command("train.py", _captured_parser(_train_script_main()))
        return [train, *_subcommands(PROG, build_parser())]


def flags(parser: argparse.ArgumentParser) -> list[str]:
    """Every option string ``parser`` accepts (``-h`` and ``--help`` included)."""
    return [option for action in parser._actions for option in action.option_strings]


def hidden_flags(parser: argparse.ArgumentParser) -> list[str]:
    """The option strings whose help is suppressed: accepted, but not in ``--help``."""
    return [option for action in parser._actions if action.help == argparse.SUPPRESS
            for option in action.option_strings]


def _anchor(name: str) -> str:
    return name.replace(".", "").replace(" ", "-")


def render(found: list[Command] | None = None) -> str:
    """The reference as Markdown: one section per command with its ``--help`` output."""
    found = commands() if found is None else found
    lines = ["## Every command's options", "",
             "What `--help` prints for `train.py` and for each subcommand of `fence-patrol` "
             "(generated from the parsers when the site is built, by "
             "`tools/mkdocs_cli_reference.py`).", ""]
    with _columns(WIDTH):
        for command in found:
            # a subcommand's prog is "fence-patrol NAME"; print the line as typed
            shown = "python train.py" if command.name == "train.py" else command.name
            lines += [f"### `{command.name}` {{#{_anchor(command.name)}}}", "",
                      "```text", f"$ {shown} --help",
                      command.parser.format_help().rstrip("\n"), "```", ""]
            hidden = hidden_flags(command.parser)
            if hidden:
                listed = ", ".join(f"`{flag}`" for flag in hidden)
                lines += [f"Also accepted, not listed by `--help` (kept for earlier command "
                          f"lines): {listed}.", ""]
    return "\n".join(lines)


def on_page_markdown(markdown: str, page: Any, **kwargs: Any) -> str:
    """Replace the marker of docs/cli.md with the generated reference."""
    if page.file.src_uri != PAGE or MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, render(), 1)
