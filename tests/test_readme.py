"""The README stays true: its config reference, quick start and CLI match the code."""

from __future__ import annotations

import re

from ehs_bench import cli
from ehs_bench.configdoc import splice

from .conftest import ROOT

README = (ROOT / "README.md").read_text()


def test_config_reference_is_generated_from_the_models():
    assert splice(README) == README, "run: python -m ehs_bench.configdoc --write-readme"


def test_quick_start_is_two_commands_and_ci_runs_the_test_command():
    block = re.search(r"^## Quick start.*?```sh\n(.*?)```", README, re.S | re.M).group(1)
    commands = [line for line in block.splitlines() if line.strip()]
    assert len(commands) == 2
    assert "ehs-bench run configs/experiments/quickstart.yaml" in commands[0]
    test_command = commands[1].split("&&")[-1].strip()
    assert test_command in (ROOT / ".ci" / "run").read_text()


def test_every_cli_option_is_documented():
    parser = cli._parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert f"ehs-bench {name}" in README
        for action in p._actions:
            for opt in action.option_strings:
                if opt not in ("-h", "--help"):
                    assert opt in README, f"{name} {opt} missing from README"
