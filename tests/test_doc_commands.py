"""Every `ssrl ...` command in a shell block of the README and the docs parses: its
sub-command exists and takes the options written (argparse only; nothing runs). Python blocks
run in test_snippets.py; a stale flag in a command a reader copies fails here."""

from __future__ import annotations

import re
import shlex

import pytest
from docs_text import pages

from ssrl.cli import PASSTHROUGH, build_parser

SHELL = {"", "bash", "sh", "console", "shell"}  # a bare block counts; a python one does not
ENV = re.compile(r"^[A-Z_][A-Z0-9_]*=\S*$")
ASSIGN = re.compile(r"""^([A-Z_][A-Z0-9_]*)=(?:"([^"]*)"|'([^']*)')$""")
VAR = re.compile(r"\$\{?([A-Za-z_]\w*)\}?|\$\{(\w+)\}")


OPERATORS = {"&&", "||", ";", "|", "&"}


def _words(line: str) -> list[str]:
    lex = shlex.shlex(line, posix=True, punctuation_chars=True)
    lex.whitespace_split = True
    lex.commenters = "#"
    return list(lex)


def _shell_blocks(text: str) -> list[str]:
    """The shell blocks of a Markdown page, fence by fence."""
    blocks, lang, lines = [], None, []
    for line in text.splitlines():
        if line.startswith("```"):
            if lang is None:
                lang, lines = line[3:].strip(), []
            else:
                if lang in SHELL:
                    blocks.append("\n".join(lines))
                lang = None
        elif lang is not None:
            lines.append(line)
    return blocks


def _split_words(value: str) -> str:
    """An unquoted $X as the shell expands it: split on blanks, each word kept as it is (no
    quote removal), so a JSON value's quotes survive into the argument."""
    return " ".join(shlex.quote(w) for w in value.split())


def _commands() -> list[tuple[str, str]]:
    """(page, command) for every `ssrl` invocation in a shell block."""
    out = []
    for page in pages():
        for block in _shell_blocks(page.read_text()):
            lines = block.replace("\\\n", " ").splitlines()
            # X="..." on a line of its own sets $X for the block; any other $NAME (a loop
            # variable the reader sets, "# S = 0, 1, 2") reads as 0.
            values = {
                m.group(1): _split_words(m.group(2) if m.group(2) is not None else m.group(3))
                for m in map(ASSIGN.match, lines)
                if m
            }
            for line in lines:
                if "ssrl " not in line:
                    continue
                line = VAR.sub(lambda m, v=values: v.get(m.group(1) or m.group(2), "0"), line)
                # A usage line's optional parts, "[--out DIR]", are checked as written out.
                words, part = [w.strip("[]") for w in _words(line) if w.strip("[]")], []
                for w in [*words, ";"]:
                    if w not in OPERATORS:
                        part.append(w)
                        continue
                    while part and ENV.match(part[0]):
                        part.pop(0)  # SSRL_POLICY=... ssrl exp1 ...
                    if part and part[0] == "ssrl":
                        out.append((page.name, shlex.join(part[1:])))
                    part = []
    return out


COMMANDS = _commands()


def test_the_pages_have_commands_to_check():
    assert len(COMMANDS) > 30, COMMANDS


@pytest.mark.parametrize("page,command", COMMANDS, ids=[f"{p}: {c[:60]}" for p, c in COMMANDS])
def test_a_documented_command_parses(page: str, command: str, capsys):
    argv = shlex.split(command)
    if argv and argv[0] in PASSTHROUGH:
        return  # its options are its own module's (checked by that study's tests)
    try:
        build_parser().parse_args(argv)
    except SystemExit as e:
        if e.code != 0:  # --help and --version exit 0
            pytest.fail(f"{page}: `ssrl {command}` does not parse: {capsys.readouterr().err}")
