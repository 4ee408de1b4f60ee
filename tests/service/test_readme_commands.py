"""Every `hjepa` command line the README shows parses as written (issue: README commands that failed
as written, such as `hjepa status SWEEP --watch` and `hjepa retry SWEEP`)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from service.cli import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"
# README placeholders -> a value of the right kind
PLACEHOLDERS = {"SWEEP": "1", "JOB": "1", "RUN": "1", "ARTIFACT": "1", "DIR": "out", "N": "2", "HOST": "localhost"}


def readme_commands() -> list[str]:
    """The `hjepa ...` lines of the README's bash blocks, one per command (split at `;`, comments cut)."""
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    commands = []
    for line in "\n".join(blocks).splitlines():
        for part in line.split("#", 1)[0].split(";"):
            part = part.strip()
            if part.startswith("hjepa "):
                commands.append(part)
    return commands


def test_the_readme_shows_commands():
    assert len(readme_commands()) >= 10


@pytest.mark.parametrize("command", readme_commands())
def test_a_readme_command_parses_as_written(command):
    words = shlex.split(command)
    words = words[: words.index(">")] if ">" in words else words  # a shell redirection is not an argument
    argv = [PLACEHOLDERS.get(word, word) for word in words[1:]]
    args = build_parser(argv[0]).parse_args(argv)  # argparse exits (a test failure) on a bad line
    assert callable(args._run)


def test_status_watch_takes_an_optional_interval():
    parse = build_parser("status").parse_args
    assert parse(["status", "1", "--watch"]).watch == 2.0
    assert parse(["status", "1", "--watch", "0.5"]).watch == 0.5
    assert parse(["status", "1"]).watch is None


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(["--version"])
    assert exit_.value.code == 0
    assert re.fullmatch(r"hjepa \d+\.\d+\.\d+\S*\n", capsys.readouterr().out)
