"""What a published package carries: licence, citation, type marker, changelog, help text on
every command-line option, shell completion (issue 37, item 17)."""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from egotraj_bench.cli import build_parser, main

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER_TITLE = "EgoTraj-Bench: Towards Robust Trajectory Prediction Under Ego-view Noisy Observations"


def pyproject() -> dict:
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())


def test_the_license_file_is_the_mit_licence_pyproject_names():
    assert pyproject()["project"]["license"] == {"text": "MIT"}
    text = (REPO_ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n") and "Copyright (c) 2026 egotraj-bench developers" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\", WITHOUT WARRANTY OF ANY KIND" in text


def test_citation_cff_cites_the_paper_with_its_bibtex_and_link():
    text = (REPO_ROOT / "CITATION.cff").read_text()
    cff = yaml.safe_load(text)
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT"
    assert cff["version"] == pyproject()["project"]["version"]
    paper = cff["preferred-citation"]
    assert paper["title"] == PAPER_TITLE and paper["url"] == "https://arxiv.org/abs/2510.00405"
    assert [a["family-names"] for a in paper["authors"]] == ["Liu", "Zhou", "Ye", "Lin", "Wang", "Liang"]
    tex = (REPO_ROOT.parent / "shared" / "docs" / "paper" / "egotraj_bench_paper.tex")
    if tex.is_file():  # the authors as the paper's LaTeX source lists them
        source = tex.read_text()
        assert " ".join(PAPER_TITLE.split()) in " ".join(source.split())
        for author in paper["authors"]:
            assert f"{author['given-names']} {author['family-names']}" in source
    bibtex = "\n".join(line[2:] for line in text.splitlines() if line.startswith("# ") and "=" in line)
    assert f"title   = {{{PAPER_TITLE}}}" in bibtex and "arXiv:2510.00405" in bibtex


def test_py_typed_is_in_the_package_and_its_package_data():
    assert (REPO_ROOT / "egotraj_bench" / "py.typed").is_file()
    assert "py.typed" in pyproject()["tool"]["setuptools"]["package-data"]["egotraj_bench"]


def test_the_changelog_has_a_section_for_this_version():
    version = pyproject()["project"]["version"]
    assert re.search(rf"^## {re.escape(version)}\b", (REPO_ROOT / "CHANGELOG.md").read_text(), re.MULTILINE)


def every_action(parser: argparse.ArgumentParser, prog: str = "egotraj-bench"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from every_action(child, f"{prog} {name}")
        else:
            yield prog, action


def test_every_command_line_option_and_argument_has_help_text():
    missing = [f"{prog} {'/'.join(action.option_strings) or action.dest}"
               for prog, action in every_action(build_parser())
               if not action.help or action.help == argparse.SUPPRESS or not action.help.strip()]
    assert missing == []
    commands = {prog for prog, _ in every_action(build_parser())}
    assert len(commands) > 10  # the walk reached the sub-commands


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_completion_prints_a_script_naming_every_command(shell, capsys):
    assert main(["completion", shell]) == 0
    script = capsys.readouterr().out
    subcommands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    for command in subcommands:
        assert command in script
    assert "--limit" in script and "--time-limit" in script


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash here")
def test_the_bash_completion_completes_commands_and_options(tmp_path, capsys):
    assert main(["completion", "bash"]) == 0
    (tmp_path / "completion.bash").write_text(capsys.readouterr().out)
    probe = ('source completion.bash\n'
             'complete_words() { COMP_WORDS=("$@"); COMP_CWORD=$(($# - 1)); _shtab_egotraj_bench; '
             'echo "${COMPREPLY[*]}"; }\n'
             'complete_words egotraj-bench ev\ncomplete_words egotraj-bench evaluate --li\n')
    out = subprocess.run(["bash", "-c", probe], cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["evaluate", "--limit"]
