"""The docs say each fact once and stay true: the flag reference is the parser's, README is short, links resolve.

- ``docs/cli.md`` is exactly what ``python -m taravln_local.eval.flag_reference`` prints, and every option
  each command's ``--help`` lists appears in that command's section;
- README.md stays under 200 lines (the newcomer's path; reference material lives in ``docs/``);
- every relative link in README.md and ``docs/*.md`` names a file that exists, and a ``#fragment`` into a
  Markdown file names one of its headings.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
from pathlib import Path

import pytest

from taravln_local.eval.cli import build_parser, main
from taravln_local.eval.flag_reference import REGENERATE, render, subcommands

REPO = Path(__file__).resolve().parents[1]
CLI_MD = REPO / "docs" / "cli.md"
README_LINES = 200
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
OPTION = re.compile(r"(?<![\w-])--[a-zA-Z][\w-]*")


def _help_of(command: str) -> str:
    """What ``python -m taravln_local.eval COMMAND --help`` prints."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    return out.getvalue()


def _sections(markdown: str) -> dict[str, str]:
    """``## `name` `` sections of the reference, by command name."""
    parts = re.split(r"^## `([\w-]+)`$", markdown, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2]))


def test_cli_reference_is_the_generators_output() -> None:
    assert CLI_MD.read_text(encoding="utf-8") == render(build_parser()), (
        f"docs/cli.md is out of date with the command-line parser; regenerate it with: {REGENERATE}")


@pytest.mark.parametrize("command", [name for name, _, _ in subcommands(build_parser())])
def test_every_option_in_help_is_in_its_commands_section(command: str) -> None:
    section = _sections(CLI_MD.read_text(encoding="utf-8")).get(command)
    assert section is not None, f"docs/cli.md has no section for {command!r}; regenerate it with: {REGENERATE}"
    documented = set(OPTION.findall(section))
    missing = set(OPTION.findall(_help_of(command))) - documented - {"--help"}
    assert not missing, (f"{command} --help lists {sorted(missing)} but docs/cli.md does not; "
                         f"regenerate it with: {REGENERATE}")


def test_the_reference_shows_defaults() -> None:
    # argparse holds SUPPRESS as every default (a config file may set the value), so the default comes from
    # the help text; without it a newcomer could not tell what a run does unless told
    run = _sections(CLI_MD.read_text(encoding="utf-8"))["run"]
    row = next(line for line in run.splitlines() if line.startswith("| `--protocol` "))
    assert "faithful" in row.split("|")[3] and "default" in row


def test_readme_is_short() -> None:
    lines = (REPO / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines < README_LINES, (f"README.md has {lines} lines (under {README_LINES} wanted): it is the "
                                  "newcomer's path; move reference material to docs/ and link it")


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation but ``-`` and ``_`` dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(markdown: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", markdown.read_text(encoding="utf-8"), flags=re.M | re.S)
    return {_slug(h) for h in re.findall(r"^#+\s+(.+)$", text, flags=re.M)}


def _doc_files() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", _doc_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(doc: Path) -> None:
    broken = []
    for target in LINK.findall(doc.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...
            continue
        path, _, fragment = target.partition("#")
        file = (doc.parent / path).resolve() if path else doc
        if not file.exists():
            broken.append(f"{target} (no file {file.relative_to(REPO) if file.is_relative_to(REPO) else file})")
        elif fragment and file.suffix == ".md" and fragment not in _anchors(file):
            broken.append(f"{target} (no heading #{fragment} in {file.name})")
    assert not broken, f"{doc.relative_to(REPO)}: broken links: {broken}"


def test_the_generator_reads_any_argparse_parser() -> None:
    # the config model will change (real booleans with a --no- form, on/off still accepted, folded
    # generation knobs): the reference must follow whatever the parser declares
    parser = argparse.ArgumentParser(prog="p")
    sub = parser.add_subparsers(dest="command")
    first = sub.add_parser("first", help="the first")
    first.add_argument("--guided", action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                       help="answers under a grammar | a pipe")
    first.add_argument("--gen_kwargs", metavar="K=V,...", help="generation settings, e.g. <max_new_tokens>")
    first.add_argument("--early_stop", nargs="?", choices=("on", "off"), default="on", help="stop early")
    first.add_argument("--hidden", help=argparse.SUPPRESS)
    second = sub.add_parser("second", help="the second")
    second.add_argument("--guided", action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                        help="answers under a grammar | a pipe")
    text = render(parser)
    assert "| `--guided` / `--no-guided` |  | answers under a grammar \\| a pipe |" in text
    assert "| `--gen_kwargs` | `K=V,...` | generation settings, e.g. \\<max_new_tokens> |" in text
    assert "| `--early_stop` | optional: `on`, `off` | stop early (default: on) |" in text
    assert "--hidden" not in text
    assert "Also `--guided` / `--no-guided`: as under [`first`](#first)." in _sections(text)["second"]


# ------------------------------------------------------------------------------------------ the package map
def test_the_package_map_is_the_generators_output() -> None:
    from taravln_local.eval import package_map

    text = package_map.DEVELOPMENT_MD.read_text(encoding="utf-8")
    assert package_map.checked_in(text) == package_map.render(), (
        f"docs/development.md's package map is out of date; regenerate it with: {package_map.REGENERATE}")


def test_a_module_added_without_a_line_fails_the_map(tmp_path) -> None:
    """Every module is in the map by name; a new module changes the map (so the test above fails until it is
    regenerated), and one without a docstring cannot be mapped at all."""
    from taravln_local.eval import package_map

    root = tmp_path / "taravln_local"
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text('"""The package."""\n')
    (root / "sub" / "__init__.py").write_text('"""A subpackage. More words here."""\n')
    (root / "sub" / "thing.py").write_text('"""Does one thing: well.\n\nDetails."""\nX = 1\n')
    before = package_map.render(root)
    assert "- `thing.py` -- Does one thing: well." in before and "**`taravln_local/sub/`**" in before
    assert "- `__init__.py` -- A subpackage." in before
    (root / "sub" / "other.py").write_text('"""Another one."""\n')
    assert package_map.render(root) != before
    (root / "sub" / "bare.py").write_text("X = 2\n")
    with pytest.raises(package_map.MissingDocstring, match="bare.py has no docstring"):
        package_map.render(root)
    shipped = [p.relative_to(package_map.PACKAGE).as_posix() for p in package_map.modules()]
    text = package_map.checked_in(package_map.DEVELOPMENT_MD.read_text(encoding="utf-8"))
    assert len(shipped) == text.count("\n- `") > 150
