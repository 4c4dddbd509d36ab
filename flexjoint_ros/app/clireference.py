"""The command-line reference of ``docs/reference/cli.md``, written from :func:`.cli.build_parser`.

The page lists each command's options with their defaults as the parser holds them, so
``test_docs`` can fail when an option is added, renamed or changes its default without the page.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from flexjoint_ros.app.cli import build_parser
from flexjoint_ros.parameters.reference import markdown_cell

__all__ = ["cli_markdown"]


def _help(action: argparse.Action) -> str:
    text = action.help or ""
    # argparse's own substitution, for the helps that say %(default)s
    return text % {**vars(action), "prog": "flexjoint"} if "%" in text else text


def _default(action: argparse.Action) -> str:
    d = action.default
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)) or d in (None, argparse.SUPPRESS):
        return ""
    if isinstance(d, Path):
        return f"`{d.as_posix()}`"
    if isinstance(d, (list, tuple)):
        return "`" + ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d) + "`"
    return f"`{d}`"


def _usage(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest.upper()}`"
    flags = ", ".join(action.option_strings)
    if action.nargs == 0:
        return f"`{flags}`"
    if action.choices is not None:
        return f"`{flags} {{{','.join(str(c) for c in action.choices)}}}`"
    return f"`{flags} {action.metavar or action.dest.upper()}`"


def cli_markdown() -> str:
    """The whole page: ``flexjoint``'s commands in the parser's order, each with its options."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help or "" for c in sub._choices_actions}
    lines = [
        "<!-- Generated from flexjoint_ros/app/cli.py by `python tools/docs_reference.py`; "
        "test/test_docs.py fails when the two disagree. -->",
        "",
        "# The command line",
        "",
        f"`flexjoint COMMAND [options]`: {parser.description} Every command says the same with `--help`;",
        "an error is one line naming the problem, with exit code 2.",
        "",
        "| command | what it does |",
        "|---|---|",
        *(f"| [`{name}`](#flexjoint-{name}) | {markdown_cell(helps.get(name, ''))} |" for name in sub.choices),
    ]
    for name, cmd in sub.choices.items():
        lines += ["", f"## flexjoint {name}", "", markdown_cell(helps.get(name, "")) + ".", ""]
        lines += ["| option | default | meaning |", "|---|---|---|"]
        for action in cmd._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            lines.append(f"| {_usage(action)} | {_default(action)} | {markdown_cell(_help(action))} |")
    return "\n".join(lines) + "\n"
