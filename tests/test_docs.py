"""The documents say what the code does (issue 29's paper cuts): the file names, the commands, the
licence and citation files a newcomer looks for."""

from __future__ import annotations

import configparser
import re

import yaml
from conftest import REPO

from sb3_cacc.cli import build_parser
from sb3_cacc.tuning.runner import BEST_CONFIG

README = (REPO / "README.md").read_text()
CLI_DOC = (REPO / "docs" / "cli.md").read_text()


def _commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return list(sub.choices)


def test_every_command_is_named_in_help_and_docs() -> None:
    commands = _commands()
    assert commands == ["train", "evaluate", "compare", "plot", "tune"]
    description = build_parser().description or ""
    words = {1: "One", 2: "Two", 3: "Three", 4: "Four", 5: "Five", 6: "Six"}
    assert CLI_DOC.startswith(f"# The `sb3_cacc` command line\n\n{words[len(commands)]} commands:")
    for name in commands:
        assert name in description and f"`{name}`" in CLI_DOC.split("\n\n")[1]


def test_readme_names_the_best_config_file_tune_writes() -> None:
    names = set(re.findall(r"best_config\.ya?ml", README))
    assert names == {BEST_CONFIG}


def test_license_citation_and_changelog() -> None:
    setup = configparser.ConfigParser()
    setup.read(REPO / "setup.cfg")
    assert setup["metadata"]["license"] == "MIT"
    assert (REPO / "LICENSE").read_text().startswith("MIT License")
    cff = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["title"] and cff["authors"] and cff["license"] == "MIT"
    from sb3_cacc import __version__

    assert cff["version"] == __version__
    assert "## Unreleased" in (REPO / "CHANGELOG.md").read_text()


def test_readme_documents_render_mode_and_when_eval_files_exist() -> None:
    assert 'render_mode="ansi"' in README
    assert "`best_model.zip` appear with the first periodic evaluation" in README
    ippo = README[README.index("from stable_baselines3 import PPO"):]
    assert ".save(" in ippo[: ippo.index("```")]  # the IPPO snippet keeps what it trained
