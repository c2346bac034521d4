"""The documents say what the code does (issue 29's paper cuts): the file names, the commands, the
licence and citation files a newcomer looks for."""

from __future__ import annotations

import configparser
import re
from pathlib import Path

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


# -- docs/spec.md: the specification the code cites --------------------------------------------

SPEC = (REPO / "docs" / "spec.md").read_text()
TEXT_SUFFIXES = {".py", ".yaml", ".yml", ".md", ".cfg", ".toml", ".txt", ".cff", ".sh"}
CODE_DIRS = ("sb3_cacc", "tests", "scripts", "tuning")
THIS = Path(__file__).resolve()
SECTION_CITATION = re.compile(r"§(\d+(?:\.\d+)*)(?:\s*[-–]\s*(\d+))?")
"""``§7``, ``§7.3``, a range ``§1-6``; a list ``§1, §4, §7`` is three matches."""


def _text_files(*roots: str) -> list[Path]:
    files = []
    for root in roots:
        path = REPO / root
        if path.is_file():
            files.append(path)
            continue
        files += [p for p in sorted(path.rglob("*")) if p.is_file() and (p.suffix in TEXT_SUFFIXES or p.name == "run")
                  and "__pycache__" not in p.parts]
    return files


def _spec_sections() -> set[str]:
    """``"7"``, ``"7.3"``, ...: the numbers of the spec's ``##``-``####`` headings."""
    return set(re.findall(r"^#{2,4} (\d+(?:\.\d+)*)\.?\s", SPEC, flags=re.MULTILINE))


def _cited(text: str) -> set[str]:
    out = set()
    for m in SECTION_CITATION.finditer(text):
        start, end = m.group(1), m.group(2)
        out |= {str(k) for k in range(int(start), int(end) + 1)} if end else {start}
    return out


def test_spec_has_the_numbered_sections() -> None:
    sections = _spec_sections()
    assert {str(k) for k in range(1, 12)} <= sections
    assert SPEC.startswith("# sb3_cacc — technical specification\n")


def test_every_section_the_code_and_docs_cite_is_in_the_spec() -> None:
    sections = _spec_sections()
    missing = {}
    for path in _text_files(*CODE_DIRS, "docs", "README.md"):
        if path.suffix == ".png":
            continue
        cited = _cited(path.read_text(encoding="utf-8"))
        if cited - sections:
            missing[str(path.relative_to(REPO))] = sorted(cited - sections)
    assert not missing, f"sections cited but not in docs/spec.md: {missing}"


def test_code_and_doc_citations_name_the_spec_file() -> None:
    # the code, the docs (the generated results page too) and the README: "docs/spec.md §10", never "SPEC §10"
    bare = [f"{path.relative_to(REPO)}:{n}: {line.strip()}"
            for path in _text_files(*CODE_DIRS, "docs", "README.md", "models/README.md") if path != THIS
            for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if re.search(r"\bSPEC\s*§|\bSPEC \d", line)]
    assert not bare, "cite docs/spec.md §N, not SPEC §N:\n" + "\n".join(bare)
    assert "docs/spec.md §" in (REPO / "sb3_cacc" / "envs" / "core.py").read_text()


def test_the_papers_numbers_cite_their_spec_section() -> None:
    assert re.search(r"^### 10\.3 The paper's numbers$", SPEC, flags=re.MULTILINE)
    heading = "## The paper's numbers (docs/spec.md §10.3)"  # the page template and its output
    for path in (REPO / "scripts" / "reproduce_paper.py", REPO / "docs" / "results" / "README.md"):
        assert heading in path.read_text(encoding="utf-8").splitlines(), path


def test_nothing_reads_or_cites_the_workplace_shared_folder() -> None:
    # A clone has no ../shared: the spec, the paper's numbers and the reference data live in the repository.
    roots = (*CODE_DIRS, "docs", ".ci", "README.md", "Makefile", "setup.cfg", "pyproject.toml", "CHANGELOG.md",
             "CITATION.cff", "models/README.md")
    pattern = re.compile(r"\.\./shared\b|/work/shared\b|\.\.\\shared\b")
    hits = [f"{path.relative_to(REPO)}:{n}" for path in _text_files(*(r for r in roots if (REPO / r).exists()))
            if path != THIS for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if pattern.search(line)]
    assert not hits, f"references to the workplace's shared folder: {hits}"


# -- the docs index and the links between reference pages ---------------------------------------

LINKED_PAGES = ("README.md", "docs/README.md", "docs/spec.md", "docs/learner.md", "docs/cli.md", "docs/architecture.md",
                "docs/benchmarks.md", "docs/notebook/learner-history.md")


def _anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens, ``-1`` … for repeats."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"#{1,6} (.*)$", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            out.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
            seen[slug] = seen.get(slug, 0) + 1
    return out


def test_links_of_the_reference_pages_resolve() -> None:
    broken = []
    for page in LINKED_PAGES:
        path = REPO / page
        for target in re.findall(r"\]\(([^)\s]+)\)", path.read_text()):
            if re.match(r"[a-z]+://", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            if not dest.exists() or (anchor and dest.suffix == ".md" and anchor not in _anchors(dest.read_text())):
                broken.append(f"{page}: {target}")
    assert not broken, f"broken links: {broken}"


def test_docs_index_lists_reference_and_notebooks() -> None:
    index = (REPO / "docs" / "README.md").read_text()
    reference, notebooks = index.split("## Reference")[1].split("## Notebooks")
    for page in ("spec.md", "architecture.md", "learner.md", "cli.md", "benchmarks.md", "../README.md#the-environment"):
        assert f"]({page})" in reference, page
    for page in ("experiments.md", "results/README.md", "notebook/learner-history.md"):
        assert f"]({page})" in notebooks, page
    assert "docs/README.md" in README and "docs/spec.md" in README  # reachable from the front door
