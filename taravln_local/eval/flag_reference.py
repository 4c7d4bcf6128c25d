"""``docs/cli.md``, the reference of every flag of every command, written from the argparse parser itself.

The parser (:func:`taravln_local.eval.cli.build_parser`) is the one place a flag is declared, so the
reference is generated from it and never typed by hand; ``tests/test_docs.py`` fails when the checked-in
file differs from what this module prints. Regenerate after changing a flag:

    python -m taravln_local.eval.flag_reference > docs/cli.md

Only argparse's public model of a parser is read (each action's option strings, ``nargs``, ``choices``,
``metavar``, ``type``, ``help`` and ``default``), so the config model behind the parser can change freely.
A flag that several commands declare identically is described once, under the first command that has it,
and listed by name under the others.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from taravln_local.eval.cli import build_parser

REGENERATE = "python -m taravln_local.eval.flag_reference > docs/cli.md"

_HEADER = f"""# Command-line reference

Every flag of every command of `python -m taravln_local.eval`, generated from the parser with
`{REGENERATE}`; a test keeps it equal to `--help`, so edit the help texts in the code, not
here. Every command also takes `-h` / `--help`. What the commands do and their exit codes:
[commands.md](commands.md); the files they write: [outputs.md](outputs.md).

`run` and `sweep` read the same keys from a TOML/JSON file (`--config`); the command line wins over the file.
"""


@dataclass(frozen=True)
class Flag:
    """One option as the reference shows it: its spellings, what it takes, and its help text."""

    names: tuple[str, ...]
    takes: str
    help: str

    @property
    def key(self) -> tuple[str, ...]:
        """The option's first spelling: a flag with this spelling under an earlier command is the same flag."""
        return self.names[:1]


def _escape(text: str) -> str:
    """Help text made safe inside a Markdown table cell (``<exp>`` would otherwise vanish as a tag)."""
    for char in ("\\", "|", "<", "*"):
        text = text.replace(char, "\\" + char)
    return " ".join(text.split())


def _takes(action: argparse.Action) -> str:
    """What follows the flag: nothing for a switch, the choices, or the metavar shaped by ``nargs``."""
    if action.nargs == 0:
        return ""
    if action.choices:
        value = ", ".join(f"`{c}`" for c in action.choices)
    else:
        value = f"`{action.metavar or action.dest.upper()}`"
        if action.type is int:
            value += " (integer)"
    shapes = {"?": "optional: {v}", "*": "any number of {v}", "+": "one or more {v}"}
    return shapes.get(str(action.nargs), "{v}").format(v=value)


def _help_text(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The help as ``--help`` prints it (``%(default)s`` and friends expanded), plus a default argparse holds."""
    formatter = parser._get_formatter()
    text = formatter._expand_help(action) if action.help else ""
    default = action.default
    if default not in (argparse.SUPPRESS, None) and not (action.nargs == 0 and default is False):
        if "default" not in text:
            text = f"{text} (default: {default})".strip()
    return _escape(text)


def flags(parser: argparse.ArgumentParser) -> list[Flag]:
    """The options of one (sub)parser in declaration order, without ``--help`` and hidden ones."""
    out = []
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if action.help == argparse.SUPPRESS or not action.option_strings:
            continue
        out.append(Flag(tuple(action.option_strings), _takes(action), _help_text(parser, action)))
    return out


def subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser, str]]:
    """``(name, parser, one-line help)`` of every subcommand, in the order ``--help`` lists them."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
            return [(name, sub, helps.get(name, "")) for name, sub in action.choices.items()]
    return []


def _section(name: str, sub: argparse.ArgumentParser, summary: str,
             described: dict[tuple[str, ...], tuple[str, Flag]]) -> list[str]:
    """One command's part: a table of its own flags, then the names of flags described under earlier commands."""
    lines = [f"## `{name}`", "", _escape(summary[:1].upper() + summary[1:]) + "."]
    if sub.description:
        lines += ["", _escape(sub.description[:1].upper() + sub.description[1:]) + "."]
    lines += ["", "| flag | takes | what it does |", "|---|---|---|"]
    shared: dict[str, list[tuple[str, ...]]] = {}
    for flag in flags(sub):
        earlier = described.get(flag.key)
        if earlier is not None and earlier[1] == flag:
            shared.setdefault(earlier[0], []).append(tuple(flag.names))
            continue
        described.setdefault(flag.key, (name, flag))
        lines.append(f"| {' / '.join(f'`{n}`' for n in flag.names)} | {flag.takes} | {flag.help} |")
    if lines[-1] == "|---|---|---|":  # no flag of its own
        lines = lines[:-3]
    if sub.epilog:
        lines += ["", _escape(sub.epilog)]
    for owner, names in shared.items():
        listed = ", ".join(" / ".join(f"`{n}`" for n in spelled) for spelled in names)
        lines += ["", f"Also {listed}: as under [`{owner}`](#{owner})."]
    return lines + [""]


def render(parser: argparse.ArgumentParser) -> str:
    """The whole reference as Markdown: a header, the command list, one section per command."""
    commands = subcommands(parser)
    lines = [_HEADER, "| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`](#{name}) | {_escape(summary)} |" for name, _, summary in commands]
    lines.append("")
    described: dict[tuple[str, ...], tuple[str, Flag]] = {}
    for name, sub, summary in commands:
        lines += _section(name, sub, summary, described)
    return "\n".join(lines)


def main() -> None:
    sys.stdout.write(render(build_parser()))


if __name__ == "__main__":
    main()
