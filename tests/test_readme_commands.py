"""The README's "## Commands" table against the parsers themselves: every command and
subcommand it shows exists, every option it names is an option of that (sub)command; and every
option of the four console scripts has a help text that shows its default (or is a flag, or is
required)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


class _Captured(Exception):
    def __init__(self, parser):
        self.parser = parser


def _capture(main) -> argparse.ArgumentParser:
    """The parser a ``main()`` builds (for the scripts that build it inside ``main``)."""

    def parse_args(self, *args, **kwargs):
        raise _Captured(self)

    mp = pytest.MonkeyPatch()
    mp.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    try:
        main([])
    except _Captured as got:
        return got.parser
    finally:
        mp.undo()
    raise AssertionError(f"{main} parsed no arguments")


def console_parsers() -> dict[str, argparse.ArgumentParser]:
    from dsam_companion.io import mocap_bridge
    from dsam_companion.runtime import cli as companion_cli
    from experiments import cli as sim_cli
    from sitl import cli as sitl_cli

    return {
        "dsam-companion": companion_cli.build_parser(),
        "dsam-sim": _capture(sim_cli.main),
        "dsam-sitl": sitl_cli.build_parser(),
        "dsam-mocap-bridge": _capture(mocap_bridge.main),
    }


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def readme_commands() -> list[tuple[str, list[str]]]:
    """(command cell, its backtick spans) of every row of the README's "## Commands" table."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        cell = re.split(r"(?<!\\)\|", line)[1]
        rows.append((cell.strip(), re.findall(r"`([^`]+)`", cell)))
    return rows


def _tool_options(script: str) -> set[str]:
    """The options in a tool's ``--help`` usage (the tools parse before they import much)."""
    r = subprocess.run(
        [sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, f"{script} --help: {r.stderr.strip()}"
    usage = r.stdout.split("\n\n", 1)[0]
    return set(OPTION.findall(usage))


def test_the_readme_has_a_command_table_for_every_console_script():
    progs = {spans[0].split()[0] for _, spans in readme_commands()}
    assert set(console_parsers()) <= progs


def row_problems(cell: str, spans: list[str], parsers: dict) -> list[str]:
    """What in one command cell of the table the parsers do not have."""
    words = spans[0].split()
    if words[0] == "python":
        script = words[1]
        if not (ROOT / script).is_file():
            return [f"{script} does not exist"]
        missing = set(OPTION.findall(cell)) - _tool_options(script)
        return [f"{script} has no option {sorted(missing)}"] if missing else []
    prog = words[0]
    if prog not in parsers:
        return [f"{prog}: not a console script of the project"]
    parser, problems = parsers[prog], []
    subs = _subparsers(parser)
    # the first span names the script; the others (`run EXP ...`) are more of its subcommands
    for i, span in enumerate(spans):
        toks = span.replace("\\|", "|").split()
        toks = toks[1:] if i == 0 else toks
        targets = [parser]
        if subs:
            if not toks or toks[0].startswith("-"):
                problems.append(f"{span}: {prog} needs a subcommand")
                continue
            names = toks[0].split("|")
            problems += [f"{span}: {prog} has no subcommand {n!r}" for n in names if n not in subs]
            targets = [subs[n] for n in names if n in subs]
        named = set(OPTION.findall(span))
        for p in targets:
            if missing := named - _options(p):
                problems.append(f"{span}: {p.prog} has no option {sorted(missing)}")
    return problems


@pytest.mark.parametrize("cell,spans", readme_commands(), ids=[c[:40] for c, _ in readme_commands()])
def test_every_command_and_option_of_the_table_exists(cell, spans):
    assert row_problems(cell, spans, console_parsers()) == []


def test_a_row_the_parsers_do_not_have_is_found():
    parsers = console_parsers()
    cell = "`dsam-sim loopback [--out DIR] [--no-such-flag]` / `fly2 EXP`"
    assert row_problems(cell, re.findall(r"`([^`]+)`", cell), parsers) == [
        "dsam-sim loopback [--out DIR] [--no-such-flag]: dsam-sim loopback has no option ['--no-such-flag']",
        "fly2 EXP: dsam-sim has no subcommand 'fly2'",
    ]
    cell = "`dsam-companion arm\\|hover [--link NAME]`"
    assert row_problems(cell, re.findall(r"`([^`]+)`", cell), parsers) == [
        "dsam-companion arm\\|hover [--link NAME]: dsam-companion has no subcommand 'hover'"
    ]


def _all_parsers():
    for prog, parser in console_parsers().items():
        yield prog, parser
        for name, sub in _subparsers(parser).items():
            yield f"{prog} {name}", sub


@pytest.mark.parametrize("prog", [p for p, _ in _all_parsers()])
def test_every_option_has_help_and_shows_its_default(prog):
    parser = dict(_all_parsers())[prog]
    bad = []
    # one of a required group is needed: none has a default to show
    needed = {id(a) for g in parser._mutually_exclusive_groups if g.required for a in g._group_actions}
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        name = "/".join(a.option_strings) or a.dest
        if not a.help:
            bad.append(f"{name}: no help text")
        elif a.nargs != 0 and a.option_strings and not (a.required or id(a) in needed):
            if "default" not in a.help:
                bad.append(f"{name}: the help does not show the default")
    assert not bad, f"{prog}: " + "; ".join(bad)
    assert "%(default)" not in parser.format_help()  # every default placeholder renders
