"""The README's commands run as written, and its methods table matches the registry."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

import magfit

README = Path(__file__).resolve().parents[2] / "README.md"
TEXT = README.read_text(encoding="utf-8")


def _console_commands() -> list[str]:
    blocks = re.findall(r"```console\n(.*?)```", TEXT, flags=re.S)
    return [line[2:] for b in blocks for line in b.splitlines() if line.startswith("$ ")]


def test_console_quickstart_runs(tmp_path):
    commands = _console_commands()
    assert commands, "README has no console quickstart"
    for cmd in commands:
        proc = subprocess.run(shlex.split(cmd), cwd=tmp_path, capture_output=True, text=True)
        assert proc.returncode == 0, f"{cmd}: {proc.stderr}"


def test_first_setup_command_runs_without_install(tmp_path):
    block = re.findall(r"```bash\n(.*?)```", TEXT, flags=re.S)[0].strip()
    steps = [s.strip() for s in block.split("&&")]
    assert steps[0].startswith("python -m pip install")
    for step in steps[1:]:
        proc = subprocess.run(shlex.split(step), cwd=tmp_path, capture_output=True, text=True)
        assert proc.returncode == 0, f"{step}: {proc.stderr}"
    assert "heading" in proc.stdout.lower()


def test_test_command_is_the_ci_command():
    block = re.findall(r"```bash\n(.*?)```", TEXT, flags=re.S)[1].strip()
    ci = (README.parent / ".ci" / "run").read_text()
    assert block in ci


@pytest.mark.parametrize("key", magfit.available_methods())
def test_every_method_in_readme_table(key):
    assert f"`{key}`" in TEXT


def test_reproduce_excerpt_is_real_output():
    # the README quotes `magfit reproduce --quick`; the quote must be what the code prints
    section = TEXT.split("## Reproducing the paper", 1)[1].split("## Beyond the paper", 1)[0]
    quoted = [
        line
        for block in re.findall(r"```text\n(.*?)```", section, flags=re.S)
        for line in block.splitlines()
        if line.strip()
    ]
    assert len(quoted) > 10
    proc = subprocess.run(["magfit", "reproduce", "--quick"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    printed = set(proc.stdout.splitlines())
    missing = [line for line in quoted if line not in printed]
    assert missing == [], missing
