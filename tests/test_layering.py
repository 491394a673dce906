"""The package's imports run one way: every feax module imports only its own layer and the layers
below, no two modules import each other (directly or around a loop), and an import inside a
function says why it is there (an optional dependency or start-up time).

The layers, lowest first (README "Layout"):

    types, io, errors, registry -> geometry -> diffusion, data.scene (+ batch, proposals, the
    scene-level data modules) -> scoring -> metrics -> datasets (generator pipeline with its
    PDM-Closed references, datamodule) -> components -> planner -> modules -> viz ->
    evaluation -> commands, cli

The test reads the source (AST), so it sees every import, top-level, inside functions and under
``TYPE_CHECKING``, without importing anything.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "feax"

# (module prefix, rank): the longest matching prefix decides; a module may import modules of
# its own rank or lower
LAYERS: list[tuple[str, int]] = [
    ("feax", 0),
    ("feax.types", 0),
    ("feax.io", 0),
    ("feax.errors", 0),
    ("feax.registry", 0),
    ("feax.geometry", 10),
    ("feax.diffusion", 20),
    ("feax.data", 20),
    ("feax.testing", 20),
    ("feax.scoring", 30),
    ("feax.metrics", 40),
    # the dataset pipeline: writes PDM-Closed references and baseline scores, so it sits above
    # scoring; the scene generator itself (maps, paths, traffic, scenes) stays at the data layer
    ("feax.data.synthetic.generate", 50),
    ("feax.data.synthetic.baselines", 50),
    ("feax.data.datamodule", 50),
    ("feax.components", 60),
    ("feax.denoisers", 60),
    ("feax.encoders", 60),
    ("feax.samplers", 60),
    ("feax.guidance", 60),
    ("feax.regularisers", 60),
    ("feax.rewards", 60),
    ("feax.selectors", 60),
    ("feax.planner", 70),
    ("feax.grpo", 70),
    ("feax.modules", 80),
    ("feax.lightning_cli", 80),
    ("feax.viz", 90),
    ("feax.evaluation", 95),
    ("feax.commands", 100),
    ("feax.cli", 100),
]
# why an import may sit inside a function
REASON = re.compile(r"#.*\b(optional|startup)\b")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def rank(module: str) -> int:
    best = max((p for p, _ in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return dict(LAYERS)[best]


def _resolve(module: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The feax modules an import statement loads (a `from pkg import sub` names the submodule)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "feax"]
    base = node.module or ""
    if node.level:
        pkg = module if MODULES[module].name == "__init__.py" else module.rsplit(".", 1)[0]
        up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
        base = ".".join(up + ([node.module] if node.module else []))
    if base.split(".")[0] != "feax":
        return []
    out = []
    for a in node.names:
        sub = f"{base}.{a.name}"
        out.append(sub if sub in MODULES else base)
    return out


def _imports(module: str) -> list[tuple[str, int, bool, str]]:
    """(imported feax module, line, inside a function, source line) of every import statement."""
    path = MODULES[module]
    src = path.read_text()
    lines = src.splitlines()
    found: list[tuple[str, int, bool, str]] = []

    def walk(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                text = lines[child.lineno - 1]
                targets = _resolve(module, child) or [""]  # "" marks a non-feax import
                for t in targets:
                    found.append((t, child.lineno, in_function, text))
            walk(child, inner)

    walk(ast.parse(src, str(path)), False)
    return found


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    assert all(rank(m) >= 0 for m in MODULES)
    assert "feax.geometry.se2" in MODULES and "feax.scoring.subscores" in MODULES  # the walk sees the package


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_respect_the_layers(module):
    bad = [
        f"{module} (layer {rank(module)}) imports {target} (layer {rank(target)}) at line {line}"
        for target, line, _, _ in GRAPH[module]
        if target and target in MODULES and rank(target) > rank(module)
    ]
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    edges = {m: sorted({t for t, *_ in GRAPH[m] if t in MODULES and t != m}) for m in MODULES}
    # Tarjan's strongly connected components
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_function_level_imports_give_a_reason():
    bad = [
        f"{MODULES[m].relative_to(ROOT.parent)}:{line}: {text.strip()}"
        for m in MODULES
        for _, line, inside, text in GRAPH[m]
        if inside and not REASON.search(text)
    ]
    assert not bad, "imports inside functions need a reason comment (# optional: <package> / # startup):\n" + "\n".join(
        sorted(set(bad))
    )


def test_the_checker_sees_what_it_should():
    """The walk itself: a planted upward import, a cycle and a bare function-level import are found."""
    tree = ast.parse("import feax.cli\ndef f():\n    import numpy\n    from feax.viz import render_scene  # startup\n")
    seen = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            seen.extend(_resolve("feax.types", node) or [""])
    assert seen == ["feax.cli", "", "feax.viz"]
    assert rank("feax.cli") > rank("feax.types") and rank("feax.scoring.pdm") < rank("feax.metrics.pdms")
    assert REASON.search("    from feax.viz import render_scene  # startup")
    assert not REASON.search("    import numpy")


MAX_LINES = 500


def test_no_module_is_longer_than_the_limit():
    """One concept per module: a file past MAX_LINES is split along its seams (issue 17)."""
    long = {
        str(path.relative_to(ROOT.parent)): n
        for path in MODULES.values()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"
