"""The package's layer contract, checked from the source: run by ``make lint`` and the test suite.

    .venv/bin/python scripts/check_layers.py

Layers, lowest first (a module imports only its own layer and the layers below; siblings separated by
``|`` do not import each other):

1. ``common``: leaves (layout, batched layers, buffers, save utilities, validation, run-state codecs);
2. ``perturbations`` | ``tabular``;
3. ``wrappers``: envs for SB3 (joint env, batched mpe2, perturbation wrapper);
4. algorithms: ``multi_agent`` (their shared base), ``maddpg``, ``m3ddpg``, ``rmarl``, ``mappo``, ``algorithms``
   (the list of them);
5. ``training`` (run states, callbacks, signals, the learned attacker) and ``robustness`` (the evaluation);
6. the package's facade ``sb3_rmarl`` (its ``__init__``);
7. ``zoo``.

Also: no import cycle between modules, and no import of a project module inside a function unless its line
says why with a ``# lazy:`` comment (an import there to dodge a cycle is what this contract forbids).
Imports under ``if TYPE_CHECKING:`` are annotations only and are not counted.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "sb3_rmarl"
LAYERS: tuple[tuple[tuple[str, ...], ...], ...] = (
    (("sb3_rmarl.common",),),
    (("sb3_rmarl.perturbations",), ("sb3_rmarl.tabular",)),
    (("sb3_rmarl.wrappers",),),
    (
        (
            "sb3_rmarl.multi_agent",
            "sb3_rmarl.maddpg",
            "sb3_rmarl.m3ddpg",
            "sb3_rmarl.rmarl",
            "sb3_rmarl.mappo",
            "sb3_rmarl.algorithms",
        ),
    ),
    (("sb3_rmarl.training", "sb3_rmarl.robustness"),),
    (("sb3_rmarl",),),
    (("sb3_rmarl.zoo",),),
)
LAZY_MARK = "# lazy:"


@dataclass(frozen=True)
class Import:
    source: str  # importing module
    target: str  # imported project module
    line: int
    in_function: bool
    lazy_reason: bool


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the package, by dotted name (``package-dir`` of pyproject.toml honoured)."""
    config = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    package_dirs = config.get("package-dir", {})
    modules: dict[str, Path] = {}
    for package in config["packages"]:
        folder = root / package_dirs.get(package, package.replace(".", "/"))
        for path in sorted(folder.glob("*.py")):
            name = package if path.stem == "__init__" else f"{package}.{path.stem}"
            modules[name] = path
    return modules


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    """The project modules ``name`` imports, with where (module level or inside a function)."""
    source = path.read_text()
    lines = source.splitlines()
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    found: list[Import] = []

    def resolve(target: str) -> str | None:
        # the longest module name the dotted target starts with (``from pkg import module`` names a module)
        candidates = [module for module in modules if target == module or target.startswith(module + ".")]
        return max(candidates, key=len, default=None)

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                if isinstance(child, ast.ImportFrom):
                    base = child.module or ""
                    if child.level:
                        parent = package.split(".")[: len(package.split(".")) - (child.level - 1)]
                        base = ".".join([*parent, base] if base else parent)
                    targets = [f"{base}.{alias.name}" for alias in child.names] + [base]
                else:
                    targets = [alias.name for alias in child.names]
                resolved = {resolve(target) for target in targets if target.startswith(PACKAGE)}
                # ``from pkg import module`` imports pkg too: count the module it names, not also pkg
                if isinstance(child, ast.ImportFrom) and len(resolved) > 1:
                    resolved.discard(resolve(targets[-1]))
                text = lines[child.lineno - 1]
                for target in sorted(t for t in resolved if t and t != name):
                    found.append(Import(name, target, child.lineno, in_function, LAZY_MARK in text))
            visit(child, in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    visit(ast.parse(source), False)
    return found


def layer_of(module: str) -> tuple[int, int] | None:
    """(layer, sibling group) of a module: the most specific prefix listed in :data:`LAYERS`."""
    best: tuple[int, int, int] | None = None
    for layer, groups in enumerate(LAYERS):
        for group, prefixes in enumerate(groups):
            for prefix in prefixes:
                matches = module == prefix or module.startswith(prefix + ".")
                if matches and (best is None or len(prefix) > best[2]):
                    best = (layer, group, len(prefix))
    return None if best is None else best[:2]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of the module-level graph, or ``None``."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := walk(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := walk(node)):
            return cycle
    return None


def violations(root: Path = ROOT) -> list[str]:
    """Every breach of the contract, one line each (empty when it holds)."""
    modules = module_files(root)
    problems: list[str] = []
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        where = layer_of(name)
        if where is None:
            problems.append(f"{name}: in no layer of scripts/check_layers.py")
            continue
        for item in imports_of(name, path, modules):
            location = f"{path.relative_to(root)}:{item.line}"
            if item.in_function and not item.lazy_reason:
                problems.append(
                    f"{location}: {name} imports {item.target} inside a function (move it to the top, or say why "
                    f"with '{LAZY_MARK} <reason>' when it is not to dodge a cycle)"
                )
            if not item.in_function:
                graph[name].add(item.target)
            target = layer_of(item.target)
            if target is None:
                continue
            if target[0] > where[0] or (target[0] == where[0] and target[1] != where[1]):
                layers = f"(layer {where[0] + 1}) imports {item.target} (layer {target[0] + 1})"
                problems.append(f"{location}: {name} {layers}")
    # a package's __init__ importing its own submodules is how packages work; other cycles are not
    cycle_graph = {
        name: {target for target in targets if not target.startswith(name + ".")} for name, targets in graph.items()
    }
    cycle = find_cycle(cycle_graph)
    if cycle:
        problems.append(f"import cycle: {' -> '.join(cycle)}")
    return problems


def main() -> int:
    problems = violations()
    for problem in problems:
        print(problem, file=sys.stderr)
    if not problems:
        print(f"layer contract holds: {len(module_files())} modules, {len(LAYERS)} layers, no cycle")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
