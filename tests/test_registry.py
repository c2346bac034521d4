"""The one learner table (:mod:`sb3_cacc.registry`, issue 28): every row's class resolves, its
shipped default config loads and builds a learner on a tiny env, its flags agree with what the
class does, the CLI, the tuner and the model files read it, and no other module of the package
tests algorithm names itself (``algo in ("damarl", "maddpg")``). Training each learner a few steps
is the business of ``test_shared_policy``, ``test_nc`` and ``test_matd3``."""

from __future__ import annotations

import argparse
import ast
import importlib.util
from pathlib import Path

import pytest

import sb3_cacc
from sb3_cacc import registry
from sb3_cacc.registry import ALGOS, LEARNERS, learner, learner_of, names

PACKAGE = Path(sb3_cacc.__file__).parent
HAS_CONTRIB = importlib.util.find_spec("sb3_contrib") is not None
ROWS = [pytest.param(name, marks=pytest.mark.skipif(spec.extra == "contrib" and not HAS_CONTRIB,
                                                   reason="sb3-contrib is not installed"))
        for name, spec in LEARNERS.items()]


@pytest.mark.filterwarnings("ignore:You have specified a mini-batch size")  # PPO's default batch on 1 platoon
@pytest.mark.parametrize("algo", ROWS)
def test_each_row_resolves_loads_its_config_and_builds(algo: str) -> None:
    from sb3_cacc.model_io import algo_class, build_model
    from sb3_cacc.run_config import default_config_path, load_train_config
    from sb3_cacc.training import make_train_env

    spec = LEARNERS[algo]
    cls = spec.load_class()
    assert cls.__name__ == spec.class_name and algo_class(algo) is cls and algo_class(spec.class_name) is cls
    assert default_config_path(algo).is_file()
    cfg = load_train_config(algo, overrides={"env.n_vehicles": "2", "n_platoons": "1", "learner.net_arch": "[8]",
                                             "learner.device": "cpu", "a2c.n_fc": "8", "a2c.n_lstm": "8"})
    model = build_model(cfg, make_train_env(cfg))
    assert type(model) is cls


@pytest.mark.parametrize("algo", ROWS)
def test_flags_agree_with_the_class(algo: str) -> None:
    spec = LEARNERS[algo]
    cls = spec.load_class()
    if spec.family == "sb3":
        from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

        assert spec.on_policy == issubclass(cls, OnPolicyAlgorithm)
    elif spec.family == "nc":
        assert spec.on_policy and spec.consensus == cls.consensus
    else:
        from sb3_cacc.matd3 import MATD3

        assert issubclass(cls, MATD3) and not spec.on_policy
    assert spec.warm_start == (spec.family == "matd3") and spec.masks_absent_agents == (spec.family == "matd3")
    assert (spec.extra == "contrib") == (spec.module == "sb3_contrib")


def test_lookups_and_one_line_errors() -> None:
    assert learner_of("MATD3") is learner("damarl") and learner_of("ppo") is LEARNERS["ppo"]
    assert names(warm_start=True) == ("damarl", "maddpg") and names("nc") == ("ia2c", "consenet", "neurcomm")
    assert registry.class_names("matd3") == ("MATD3", "MADDPG")
    with pytest.raises(ValueError, match=r"^algo='dqn' is not known; allowed values: damarl, maddpg, td3"):
        learner("dqn")
    with pytest.raises(ValueError, match="algo='MATD3' is not known"):  # a class name is no --algo name
        learner("MATD3")
    with pytest.raises(TypeError, match="no flag"):
        names(centralised=True)
    assert registry.or_list(("a",)) == "a" and registry.or_list(("a", "b", "c")) == "a, b or c"


def _choices(parser: argparse.ArgumentParser, command: str) -> tuple[str, ...]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return tuple(next(a for a in sub._actions if "--algo" in a.option_strings).choices)


def test_cli_tuner_config_and_model_files_read_the_registry() -> None:
    from sb3_cacc import model_io, run_config, sb3_algos
    from sb3_cacc.cli import build_parser
    from sb3_cacc.matd3 import serialization
    from sb3_cacc.nc.config import NC_ALGOS

    parser = build_parser()
    assert _choices(parser, "train") == ALGOS == run_config.ALGOS
    assert _choices(parser, "tune") == names(tunable=True) == ("damarl", "maddpg", "td3")
    assert tuple(model_io.LEARNER_CLASSES) == ALGOS and model_io.MODEL_CLASSES == registry.class_names()
    assert tuple(sb3_algos.SB3_ALGOS) == names("sb3") and NC_ALGOS == names("nc")
    assert serialization.MATD3_CLASSES == registry.class_names("matd3")


def _print_help(command: str) -> None:
    from sb3_cacc.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])


def test_algo_help_is_the_registry_s_summaries(capsys: pytest.CaptureFixture[str]) -> None:
    for command, algos in (("train", ALGOS), ("tune", names(tunable=True))):
        _print_help(command)
        text = " ".join(capsys.readouterr().out.split())  # argparse's line breaks out
        entry = text[text.index("--algo {" + ",".join(algos) + "} "):]
        for name in algos:  # every name with its summary: a new row needs no edit of the CLI
            assert f"{name} = " in entry or f"{name}, " in entry, (command, name)
            assert LEARNERS[name].summary in entry, (command, name)
        assert f"default {registry.DEFAULT_ALGO}" in entry or f"default: {registry.DEFAULT_ALGO}" in entry
    described = registry.describe(("damarl", "td3", "ppo", "tqc", "ia2c", "neurcomm"))
    contrib = "(needs sb3-contrib: pip install 'sb3_cacc[contrib]')"
    assert described.startswith(f"damarl = {LEARNERS['damarl'].summary}; td3, ppo = {LEARNERS['td3'].summary}; "
                                f"tqc = {LEARNERS['tqc'].summary} {contrib}; ia2c, neurcomm = ")
    with pytest.raises(ValueError, match="one-line summary"):
        registry.Learner("new", "mod:New", "sb3", "NEW")


def test_the_docs_list_every_algo() -> None:
    usage = next(line for line in (PACKAGE.parent / "docs" / "cli.md").read_text().splitlines()
                 if line.startswith("sb3_cacc train [--algo"))
    assert usage.startswith("sb3_cacc train [--algo {" + ",".join(ALGOS) + "}]")


# -- no name tests outside the registry ---------------------------------------------------------

_NAMES = set(LEARNERS) | {spec.class_name for spec in LEARNERS.values()}


def _strings(node: ast.AST) -> list[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
    return []


def _name_tests(path: Path, root: Path = PACKAGE) -> list[str]:
    """``file:line: test`` of each comparison in ``path`` that tests learner names: a learner or
    class name compared with something called ``algo``, or a literal collection of two or more
    learner names."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Compare):
            continue
        operands = [node.left, *node.comparators]
        literals = [_strings(n) for n in operands]
        about_algo = any("algo" in ast.unparse(n) for n in operands if not _strings(n))
        named = {s for group in literals for s in group} & _NAMES
        collection = any(len(group) >= 2 and set(group) <= _NAMES for group in literals)
        if (named and about_algo) or collection:
            out.append(f"{path.relative_to(root)}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_name_checker_finds_name_tests(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text('if cfg.algo not in ("damarl", "maddpg"):\n    pass\nok = name in ("env", "a2c")\n'
                     'x = meta["algo"] == "MATD3"\ny = kind in ["ppo", "a2c"]\n')
    found = [line.split(": ", 1)[1] for line in _name_tests(probe, tmp_path)]
    assert found == ["cfg.algo not in ('damarl', 'maddpg')", "meta['algo'] == 'MATD3'", "kind in ['ppo', 'a2c']"]


def test_no_module_but_the_registry_tests_algo_names() -> None:
    found = [hit for path in sorted(PACKAGE.rglob("*.py")) if path.name != "registry.py" or path.parent != PACKAGE
             for hit in _name_tests(path)]
    assert not found, "ask sb3_cacc.registry (a flag of the learner's row) instead:\n" + "\n".join(found)
