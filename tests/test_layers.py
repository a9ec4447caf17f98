"""The import contract of the package's layers, checked on its source (no import is run):

    base (errors, memory, io) -> libraries (ground, terrain) -> config -> model -> sim
    -> analysis, reference -> applications (cli, sweep, envs, render)

A module imports only from its own layer or the layers below it; module-level imports make no
cycle; below the applications every import of the package is at the top of its module (the
applications may import lazily, so ``taichi-vehicle --help`` and ``import taichi_vehicle``
load no Taichi); an underscore-private name is imported only within its own part; the
package never loads ``tools/``; pyproject.toml lists every package.
"""

import ast
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "taichi_vehicle"

LAYERS = [
    ("base", ("errors", "memory", "io")),
    ("libraries", ("ground", "terrain")),
    ("config", ("config",)),
    ("model", ("model",)),
    ("sim", ("sim",)),
    ("analysis", ("analysis", "reference")),
    ("applications", ("cli", "sweep", "envs", "render")),
]
RANK = {part: i for i, (_, parts) in enumerate(LAYERS) for part in parts}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def part_of(module: str) -> str | None:
    """The first component below ``taichi_vehicle`` (its layer's key); None: the package's
    own ``__init__``/``__main__``."""
    bits = module.split(".")
    return bits[1] if len(bits) > 1 and bits[1] not in ("__main__",) else None


def _type_checking(node) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports(path: Path, name: str | None = None):
    """(target module, imported names, line, at module level) of every import of the package
    in the file (the module ``name``, by default from its path), resolved to absolute names;
    imports under ``if TYPE_CHECKING:`` skipped."""
    name = name or module_name(path)
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text())
    out = []

    def visit(node, top):
        for child in ast.iter_child_nodes(node):
            if _type_checking(child):
                continue
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            if isinstance(child, ast.ClassDef):
                inner = top               # class bodies run at import
            if isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg.split(".")[:len(pkg.split(".")) - child.level + 1]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if target.split(".")[0] == "taichi_vehicle":
                    out.append((target, [a.name for a in child.names], child.lineno, top))
            elif isinstance(child, ast.Import):
                for a in child.names:
                    if a.name.split(".")[0] == "taichi_vehicle":
                        out.append((a.name, [], child.lineno, top))
            visit(child, inner)
    visit(tree, True)
    return out


FILES = sorted(PKG.rglob("*.py"))


def _is_module(dotted: str) -> bool:
    p = ROOT / Path(*dotted.split("."))
    return p.is_dir() or p.with_suffix(".py").is_file()


def _targets(target: str, names: list[str]) -> list[str]:
    """The modules an import loads: ``from a import b`` loads a.b where b is a module."""
    mods = [f"{target}.{n}" for n in names if _is_module(f"{target}.{n}")]
    return mods or [target]


def test_every_module_is_in_a_layer():
    parts = {part_of(module_name(f)) for f in FILES} - {None}
    assert parts <= set(RANK), f"modules outside the layers: {sorted(parts - set(RANK))}"


def test_imports_go_down_the_layers_only():
    bad = []
    for f in FILES:
        me = part_of(module_name(f))
        if me is None:
            continue
        for target, names, line, _top in imports(f):
            for mod in _targets(target, names):
                other = part_of(mod)
                if other is not None and RANK[other] > RANK[me]:
                    bad.append(f"{f.relative_to(ROOT)}:{line}: {me} ({LAYERS[RANK[me]][0]}) imports {mod} "
                               f"({LAYERS[RANK[other]][0]})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_below_the_applications_every_import_is_at_the_top():
    apps = RANK["cli"]
    bad = [f"{f.relative_to(ROOT)}:{line}: import of {target} inside a function"
           for f in FILES if (p := part_of(module_name(f))) is not None and RANK[p] < apps
           for target, _names, line, top in imports(f) if not top]
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph = {}
    for f in FILES:
        me = module_name(f)
        deps = set()
        for target, names, _line, top in imports(f):
            if top:
                deps.update(m for m in _targets(target, names) if m != me)
        graph[me] = deps
    # a package's __init__ re-exporting its own modules is not a cycle of those modules
    def edges(m):
        return {d for d in graph.get(m, ()) if d in graph and not (m.startswith(d + ".") and
                                                                  (ROOT / Path(*d.split(".")) / "__init__.py").exists())}
    state, stack, cycles = {}, [], []

    def dfs(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(edges(m)):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                dfs(d)
        stack.pop()
        state[m] = 2
    for m in sorted(graph):
        if m not in state:
            dfs(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_private_names_stay_within_their_part():
    bad = []
    for f in FILES:
        me = part_of(module_name(f))
        for target, names, line, _top in imports(f):
            for n in names:
                if n.startswith("_") and not n.startswith("__") and part_of(target) != me:
                    bad.append(f"{f.relative_to(ROOT)}:{line}: imports {target}.{n}")
    assert not bad, "underscore-private names imported across parts:\n" + "\n".join(bad)


def test_the_package_never_loads_tools():
    """No module of the package changes sys.path or names the checkout's tools/ folder."""
    for f in FILES:
        text = f.read_text()
        assert "sys.path" not in text and not re.search(r"[\"']tools[/\"']", text), f


def test_pyproject_lists_every_package():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(meta["tool"]["setuptools"]["packages"])
    found = {module_name(p.parent / "__init__.py") for p in PKG.rglob("__init__.py")}
    assert found | {"taichi_vehicle.scenes"} == listed


@pytest.mark.parametrize("bad", ["from ..sim.simulator import Simulator\n", "    from ..cli import app\n"])
def test_the_checker_sees_an_upward_import(tmp_path, bad):
    """The contract's own check: an import from config up to sim or cli, at the top or in a
    function, is found and resolved."""
    f = tmp_path / "probe.py"
    f.write_text("def f():\n" + bad if bad.startswith(" ") else bad)
    found = imports(f, "taichi_vehicle.config.probe")
    assert len(found) == 1
    target, names, _line, top = found[0]
    assert part_of(_targets(target, names)[0]) in ("sim", "cli") and top == (not bad.startswith(" "))
