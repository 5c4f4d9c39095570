"""The package's import structure: no import cycles (function-local imports included)
and no library module importing a command-line module.

The scan reads the sources with `ast` (nothing is imported): module ``a`` depends on
``b`` when any ``import``/``from ... import`` statement anywhere in ``a`` (module level,
inside a function, under ``TYPE_CHECKING``) names ``b`` or something inside it;
importing ``p.q.r`` also runs the ``__init__`` of ``p.q``, so ``a`` depends on that
package too (unless ``a`` is inside it).
"""

from __future__ import annotations

import ast
import os

import pytest

PACKAGE_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "jaxpole")


def _modules(package_dir: str) -> dict[str, str]:
    """Dotted module name -> source path, for every ``.py`` file under the package."""
    parent = os.path.dirname(os.path.abspath(package_dir))
    out = {}
    for folder, _, files in os.walk(package_dir):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, parent)[:-3].split(os.sep)
                if rel[-1] == "__init__":
                    rel = rel[:-1]
                out[".".join(rel)] = path
    return out


def _targets(module: str, node: ast.AST, modules: dict[str, str]) -> set[str]:
    """The package modules one import statement of ``module`` runs."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = module.split(".")
            if not modules[module].endswith("__init__.py"):
                pkg = pkg[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                 for a in node.names]
    out = set()
    for name in names:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        if not name or name == module:
            continue
        out.add(name)
        parts = name.split(".")
        for k in range(2, len(parts)):  # the packages on the way (the root aside)
            pkg = ".".join(parts[:k])
            if pkg in modules and pkg != module and not module.startswith(pkg + "."):
                out.add(pkg)
    return out


def import_graph(package_dir: str) -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its source."""
    modules = _modules(package_dir)
    graph = {}
    for module, path in modules.items():
        with open(path) as f:
            tree = ast.parse(f.read(), filename=path)
        graph[module] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[module] |= _targets(module, node, modules)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's
    algorithm, iterative), each sorted; a module importing itself is not counted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        cycles.append(sorted(comp))
    return sorted(cycles)


def _is_cli(module: str) -> bool:
    last = module.rpartition(".")[2]
    return last in ("cli", "__main__") or last.endswith("_cli")


def _write_package(root, files: dict[str, str]) -> str:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return str(root / "pkg")


@pytest.fixture(scope="module")
def graph():
    return import_graph(PACKAGE_DIR)


def test_the_scan_finds_a_cycle_through_a_function_local_import_and_a_package(
        tmp_path):
    # pkg.a -> pkg.sub.b (and so pkg.sub) at module level; pkg.sub/__init__ ->
    # pkg.sub.c; pkg.sub.c -> pkg.a inside a function: one cycle {a, sub, sub.c};
    # pkg.sub.b and pkg.d (relative import of a) sit outside it.
    pkg = _write_package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg.sub.b import f\n",
        "pkg/sub/__init__.py": "from . import c\n",
        "pkg/sub/b.py": "import os\n",
        "pkg/sub/c.py": "def g():\n    from ..a import f\n    return f\n",
        "pkg/d.py": "from .a import f\n",
    })
    g = import_graph(pkg)
    assert g["pkg.a"] == {"pkg.sub.b", "pkg.sub"}
    assert g["pkg.sub"] == {"pkg.sub.c"}
    assert g["pkg.sub.c"] == {"pkg.a"}
    assert g["pkg.d"] == {"pkg.a"}
    assert import_cycles(g) == [["pkg.a", "pkg.sub", "pkg.sub.c"]]
    # the same package without the function-local import has none
    (tmp_path / "pkg/sub/c.py").write_text("def g():\n    return 1\n")
    assert import_cycles(import_graph(pkg)) == []


def test_jaxpole_has_no_import_cycle(graph):
    assert "jaxpole.simulate" in graph and "jaxpole.controller" in graph
    assert import_cycles(graph) == []


def test_the_controller_contract_sits_below_simulate_and_the_controllers(graph):
    assert graph["jaxpole.controller"] == set()  # imports nothing from jaxpole
    assert "jaxpole.controller" in graph["jaxpole.simulate"]
    assert not any(m.startswith("jaxpole.controllers") for m in
                   graph["jaxpole.simulate"])


def test_the_controller_contract_is_imported_from_its_one_home():
    # `Controller` and `make_controller` live in jaxpole.controller; nothing imports
    # them from the controllers package
    offenders = []
    for module, path in _modules(PACKAGE_DIR).items():
        with open(path) as f:
            tree = ast.parse(f.read(), filename=path)
        for node in ast.walk(tree):
            if (isinstance(node, ast.ImportFrom) and node.module
                    and node.module.startswith("jaxpole.controllers")
                    and {a.name for a in node.names} & {"Controller",
                                                        "make_controller"}):
                offenders.append(module)
    assert offenders == []


def test_no_library_module_imports_a_cli_module(graph):
    clis = {m for m in graph if _is_cli(m)}
    assert {"jaxpole.cli", "jaxpole.experiments.cli", "jaxpole.rl.cli",
            "jaxpole.sysid.cli"} <= clis
    offenders = {m: sorted(graph[m] & clis) for m in graph
                 if not _is_cli(m) and graph[m] & clis}
    assert offenders == {}


ROOT = os.path.dirname(PACKAGE_DIR)
SCRIPT_DIRS = ("eval", "train", "benchmarks")


def _scripts() -> list[str]:
    return sorted(os.path.join(ROOT, d, name) for d in SCRIPT_DIRS
                  for name in os.listdir(os.path.join(ROOT, d))
                  if name.endswith(".py"))


def _jaxpole_names(path: str) -> list[tuple[int, str, str]]:
    """``(line, module, name)`` for every jaxpole name a script takes: each
    ``from jaxpole.m import name`` and each ``alias.name`` where ``alias`` was
    bound by ``import jaxpole.m as alias`` or ``from jaxpole[.p] import m``, a
    module (read with `ast`; the script is not run)."""
    import importlib

    with open(path) as f:
        tree = ast.parse(f.read())
    modules: dict[str, str] = {}  # alias -> the jaxpole module it names
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxpole") and a.asname:
                    modules[a.asname] = a.name
        elif (isinstance(node, ast.ImportFrom) and node.module
              and node.module.split(".")[0] == "jaxpole" and not node.level):
            for a in node.names:
                out.append((node.lineno, node.module, a.name))
                full = f"{node.module}.{a.name}"
                try:
                    importlib.import_module(full)
                except ImportError:
                    continue
                modules[a.asname or a.name] = full
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules):
            out.append((node.lineno, modules[node.value.id], node.attr))
    return out


@pytest.mark.parametrize("path", _scripts(), ids=lambda p: os.path.relpath(p, ROOT))
def test_every_jaxpole_name_a_script_uses_exists(path):
    import importlib

    missing = []
    for line, module, name in _jaxpole_names(path):
        owner = importlib.import_module(module)
        if not hasattr(owner, name):
            try:
                importlib.import_module(f"{module}.{name}")
            except ImportError:
                missing.append(f"line {line}: {module}.{name}")
    assert not missing, f"{os.path.relpath(path, ROOT)} uses names jaxpole lacks: " \
                        f"{missing}"


def test_the_script_scan_finds_a_name_that_is_gone(tmp_path):
    script = tmp_path / "s.py"
    script.write_text("from jaxpole.experiments import scenario\n"
                      "scenario.lab_sensing()\nscenario.trials\n")
    names = _jaxpole_names(str(script))
    assert (2, "jaxpole.experiments.scenario", "lab_sensing") in names
    import jaxpole.experiments.scenario as scenario

    assert not hasattr(scenario, "lab_sensing") and hasattr(scenario, "trials")
