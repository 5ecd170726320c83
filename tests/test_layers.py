"""The package's layers import downwards only, and no import of the package hides inside a
function (where it would dodge a cycle). Read from the source with ``ast``, so nothing runs."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_simmetric"

# Lower layers first; a module may import its own layer and the ones below.
LAYERS = {
    "utils": 0,
    "checkpoint": 0,
    "folders": 0,
    "precision": 0,
    "version": 0,
    "envs": 1,
    "gym": 2,
    "data": 2,
    "modules": 3,
    "objectives": 3,
    "config": 4,
    "schema": 4,  # the recipes' config nodes, from the settings of pretrain and dqn
    "pretrain": 4,
    "dqn": 4,
    "analysis": 5,
    "reproduce": 6,
    "__init__": 7,  # the package root re-exports
}
# Known exceptions, each with its reason; the list only shrinks.
KNOWN: set[tuple[str, str, str]] = set()


def _layer_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path):
    """``(imported module, enclosing function or None)`` for each import of the package."""
    tree = ast.parse(path.read_text())

    def visit(node, function):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else function
            if isinstance(child, ast.ImportFrom) and child.module and child.module.startswith("torchrl_simmetric"):
                yield child.module, function
            elif isinstance(child, ast.Import):
                for alias in child.names:
                    if alias.name.startswith("torchrl_simmetric"):
                        yield alias.name, function
            yield from visit(child, inner)

    yield from visit(tree, None)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        yield (name[: -len(".__init__")] if name.endswith(".__init__") else name), path


def test_every_module_has_a_layer():
    missing = {_layer_of(name) for name, _ in _modules() if name != "torchrl_simmetric"} - set(LAYERS)
    assert not missing, f"give these modules a layer in tests/test_layers.py: {sorted(missing)}"


def test_imports_go_downwards_and_none_hides_in_a_function():
    problems = []
    for name, path in _modules():
        own = _layer_of(name) if name != "torchrl_simmetric" else "__init__"
        for target, function in _imports(path):
            other = _layer_of(target) if target != "torchrl_simmetric" else "__init__"
            known = (own, other, function) in KNOWN
            if LAYERS[other] > LAYERS[own] and not known:
                problems.append(f"{name} imports {target} (layer {other} above {own})")
            if function is not None and not known:
                problems.append(f"{name}.{function} imports {target} inside the function")
    assert not problems, "\n".join(problems)


def test_the_checker_sees_an_upward_and_a_hidden_import(tmp_path):
    # The checker itself: a module written here with both faults is reported.
    path = tmp_path / "bad.py"
    path.write_text("from torchrl_simmetric.analysis import x\n\ndef f():\n    from torchrl_simmetric.utils import y\n")
    found = list(_imports(path))
    assert ("torchrl_simmetric.analysis", None) in found and ("torchrl_simmetric.utils", "f") in found
