"""No import runs back up: each module of the package imports only its own floor or lower ones
(docs/architecture.md), and no two subpackages import each other, directly or round a longer
circle, not even within a floor. Checked on the source (every import statement, lazy ones inside
functions included)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_cacc

PACKAGE = Path(sb3_cacc.__file__).parent
FLOORS = {
    "common": 0, "steps": 0, "utils": 0, "registry": 0,
    "envs": 1, "wrappers": 1, "controllers": 1, "optimal_control": 1, "model_zip": 1,
    "matd3": 2, "nc": 2, "sb3_algos": 2,
    "run_config": 3, "evaluation": 3, "plotting": 3,
    "model_io": 4, "callbacks": 4, "warm_start": 4,
    "run_folder": 5, "training": 5, "loading": 5,
    "cli": 6, "tuning": 6, "__main__": 6,
}
"""The floor of each top-level module or subpackage of sb3_cacc (``__init__``: the package itself)."""


def _top(module: str) -> str | None:
    """``sb3_cacc.envs.core`` -> ``envs``; ``None`` for the package root or another package."""
    parts = module.split(".")
    return parts[1] if parts[0] == "sb3_cacc" and len(parts) > 1 else None


def _imports(path: Path) -> set[str]:
    """Absolute names of the sb3_cacc modules ``path`` imports."""
    package = ".".join(("sb3_cacc", *path.relative_to(PACKAGE).parts[:-1]))  # what a relative import starts from
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("sb3_cacc")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
                names = [name] if node.module else [f"{name}.{a.name}" for a in node.names]
            else:
                names = [node.module] if node.module and node.module.startswith("sb3_cacc") else []
            out |= set(names)
    return out


def test_every_module_has_a_floor() -> None:
    tops = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in PACKAGE.rglob("*.py")}
    assert tops - {"__init__"} <= set(FLOORS), sorted(tops - set(FLOORS) - {"__init__"})


def test_no_import_runs_back_up() -> None:
    violations = []
    for path in sorted(PACKAGE.rglob("*.py")):
        own = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for name in _imports(path):
            top = _top(name)
            if top is not None and top in FLOORS and FLOORS[top] > FLOORS[own]:
                violations.append(f"{path.relative_to(PACKAGE)} (floor {FLOORS[own]}) imports {name} "
                                  f"(floor {FLOORS[top]})")
    assert not violations, "\n".join(violations)


def _subpackage_graph() -> dict[str, dict[str, str]]:
    """``{a: {b: file}}``: top-level module ``a`` imports ``b`` (in ``file``, the first one that does)."""
    graph: dict[str, dict[str, str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        own = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        for name in sorted(_imports(path)):
            top = _top(name)
            if own != "__init__" and top is not None and top != own:
                graph.setdefault(own, {}).setdefault(top, str(path.relative_to(PACKAGE)))
    return graph


def _find_circle(graph: dict[str, dict[str, str]]) -> list[str] | None:
    """One circle ``[a, b, ..., a]`` of ``graph``, or ``None`` (depth-first search)."""
    done: set[str] = set()

    def visit(node: str, path: list[str]) -> list[str] | None:
        if node in path:
            return path[path.index(node):] + [node]
        if node in done:
            return None
        for nxt in sorted(graph.get(node, {})):
            circle = visit(nxt, path + [node])
            if circle:
                return circle
        done.add(node)
        return None

    for start in sorted(graph):
        circle = visit(start, [])
        if circle:
            return circle
    return None


def test_find_circle() -> None:
    assert _find_circle({"a": {"b": ""}, "b": {"c": ""}}) is None
    assert _find_circle({"a": {"b": ""}, "b": {"c": ""}, "c": {"a": ""}}) == ["a", "b", "c", "a"]


def test_no_import_circle_between_subpackages() -> None:
    graph = _subpackage_graph()
    circle = _find_circle(graph)
    assert circle is None, "import circle: " + " -> ".join(
        f"{a} ({graph[a][b]})" for a, b in zip(circle, circle[1:])) + f" -> {circle[-1]}"


def _module_level_names(path: Path) -> set[str]:
    """The names a module assigns at its top level."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


@pytest.mark.parametrize("name", ["METADATA_NAME", "WEIGHTS_NAME"])
def test_zip_entry_names_are_defined_once(name: str) -> None:
    """``METADATA_NAME`` and ``WEIGHTS_NAME`` (the JSON and weights entries of every sb3_cacc model
    zip) have one definition each, the others import it: the MATD3, SB3 and A2C-family zips cannot
    drift apart."""
    defined = [str(p.relative_to(PACKAGE)) for p in sorted(PACKAGE.rglob("*.py")) if name in _module_level_names(p)]
    assert defined == ["model_zip.py"]


def test_the_package_root_imports_no_torch() -> None:
    """``import sb3_cacc`` (``__version__``, the lazy learner names) loads neither torch nor SB3;
    :mod:`sb3_cacc.envs` does (its batched env is an SB3 ``VecEnv``), so no lighter promise is made."""
    code = "import sys, sb3_cacc; print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=PACKAGE.parent)
    assert out.stdout.strip() == "[]"


PRIVATE_API_HOME = "common/acceleration.py"
"""The one module that may use private torch / numpy / SB3 API (issue 28), each use behind a check."""
UPSTREAM = ("torch", "numpy", "stable_baselines3")
OTHER_LIBRARIES_PRIVATE = {"_getframe": "Python's sys._getframe", "_trial_id": "optuna's FrozenTrial._trial_id"}
"""Underscored attributes of other libraries (not torch, numpy or SB3: outside this check)."""


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _names_sb3_cacc_defines() -> set[str]:
    """Every name the package defines itself: functions, classes, assigned names and attributes."""
    names: set[str] = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, (ast.Store, ast.Del)):
                names.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
    return names


def _chain_root(node: ast.expr) -> ast.expr:
    while isinstance(node, (ast.Attribute, ast.Subscript, ast.Call)):
        node = node.func if isinstance(node, ast.Call) else node.value
    return node


def _private_api_uses(path: Path, own: set[str]) -> list[str]:
    """Where ``path`` uses private torch / numpy / SB3 API:

    - an import from a module with an underscored part (``torch._inductor``), or of an
      underscored name (``from torch.optim.optimizer import _global_optimizer_pre_hooks``);
    - an underscored attribute on a module imported from them (``th._foreach_add_``,
      ``th.ops.aten._unsafe_view``);
    - an underscored attribute of another object (not ``self``, ``cls`` or ``super()``: a subclass
      of an SB3 class uses its own inherited state as SB3's algorithms do) whose name the package
      does not define itself, so that it can only be someone else's private (SB3 noise's ``_mu``, an
      optimizer's ``_optimizer_step_pre_hooks``).
    """
    tree = ast.parse(path.read_text())
    upstream: set[str] = set()  # names bound to torch / numpy / SB3 modules and objects by imports
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in UPSTREAM:
                    upstream.add(alias.asname or alias.name.split(".")[0])
                    if any(_is_private(part) for part in alias.name.split(".")):
                        found.append(f"{node.lineno}: import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level \
                and node.module.split(".")[0] in UPSTREAM:
            upstream |= {alias.asname or alias.name for alias in node.names}
            private = [a.name for a in node.names if _is_private(a.name)]
            if any(_is_private(part) for part in node.module.split(".")) or private:
                found.append(f"{node.lineno}: from {node.module} import {', '.join(a.name for a in node.names)}")
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _is_private(node.attr)):
            continue
        root = _chain_root(node.value)
        if isinstance(root, ast.Name) and root.id in upstream:
            found.append(f"{node.lineno}: {ast.unparse(node)}")
        elif not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")) \
                and not (isinstance(node.value, ast.Call) and ast.unparse(node.value.func) == "super") \
                and node.attr not in own and node.attr not in OTHER_LIBRARIES_PRIVATE:
            found.append(f"{node.lineno}: {ast.unparse(node)}")
    return found


def test_private_torch_numpy_sb3_api_is_used_in_the_acceleration_module_only() -> None:
    """Issue 28: private torch / numpy / SB3 internals live in one module,
    ``sb3_cacc/common/acceleration.py``, each behind a check with the public call as fallback."""
    own = _names_sb3_cacc_defines()
    found = {str(p.relative_to(PACKAGE)): uses for p in sorted(PACKAGE.rglob("*.py"))
             if (uses := _private_api_uses(p, own))}
    assert set(found) == {PRIVATE_API_HOME}, {k: v for k, v in found.items() if k != PRIVATE_API_HOME}
    assert any("_fused_adam_" in use for use in found[PRIVATE_API_HOME])  # the scan sees what it looks for


def test_the_private_api_scan_finds_each_kind(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text("import torch as th\nfrom numpy._core.umath import clip\n"
                      "from torch.optim.optimizer import _global_optimizer_pre_hooks\n"
                      "def f(noise, opt):\n    th._foreach_add_([], 1)\n    th.ops.aten._unsafe_view\n"
                      "    noise._mu\n    opt._optimizer_step_pre_hooks\n    self._n_updates\n    th.nn.Module\n")
    uses = _private_api_uses(sample, own=set())
    assert sorted(u.split(":")[0] for u in uses) == ["2", "3", "5", "6", "7", "8"], uses
