"""The layout's acceptance checks (issue 12), read statically from the source with ``ast``: no import cycle
between closerange's modules, no module over 900 lines, no private name imported across packages, and no test
that uses a private closerange name.

Private: a name or module whose last part starts with one underscore (not a dunder). Within ``src`` a private
name belongs to its package (a top-level module such as ``lsq.py`` is a package of its own), and
``closerange._util`` to the whole of closerange (the toolbox below every layer). Tests use public names only,
``_util`` included: they import nothing private, reach no private attribute of a closerange object and patch
none by name.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
TESTS = ROOT / "tests"
PACKAGE = "closerange"
MAX_LINES = 900


def _private(part):
    return part.startswith("_") and not part.startswith("__")


def module_files(src, package=PACKAGE):
    """``{dotted name: path}`` of every module of ``package`` below ``src``; a package is its ``__init__``."""
    out = {}
    for path in sorted((Path(src) / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_package(name, files):
    return files[name].name == "__init__.py"


def _resolve(importer, node, files, package):
    """The modules an ``import``/``from ... import`` names, with the names taken from each: [(module, name or
    None, line)]. ``from pkg import sub`` names the module ``pkg.sub`` where it is one."""
    if isinstance(node, ast.Import):
        return [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == package]
    if node.level:
        base = importer.split(".") if _is_package(importer, files) else importer.split(".")[:-1]
        base = base[:len(base) - node.level + 1]
        module = ".".join(base + ([node.module] if node.module else []))
    else:
        module = node.module or ""
    if module.split(".")[0] != package:
        return []
    out = []
    for a in node.names:
        sub = f"{module}.{a.name}"
        out.append((sub, None, node.lineno) if sub in files else (module, a.name, node.lineno))
    return out


def import_edges(src, package=PACKAGE):
    """``{module: [(imported module, name or None, line)]}`` over every import of every module, also those in
    function bodies (they run too); the implicit import of a parent package is not an edge."""
    files = module_files(src, package)
    edges = {}
    for name, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        edges[name] = [edge for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                       for edge in _resolve(name, node, files, package) if edge[0] in files]
    return edges, files


def import_cycles(edges):
    """Every cycle of the import graph, each once, as a list of modules (Tarjan's strongly connected
    components of more than one module, or a module importing itself)."""
    graph = {m: sorted({t for t, _, _ in targets}) for m, targets in edges.items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def long_modules(src, package=PACKAGE, limit=MAX_LINES):
    """``[(path, lines)]`` of the modules longer than ``limit`` lines."""
    return [(path, n) for path in module_files(src, package).values()
            if (n := len(path.read_text().splitlines())) > limit]


def _owner(module, files):
    """The package a private part of ``module`` belongs to: a top-level module is its own package."""
    parts = module.split(".")
    if len(parts) == 2 and not _is_package(module, files):
        return module
    return module if _is_package(module, files) else ".".join(parts[:-1])


def _inside(importer, owner):
    return importer == owner or importer.startswith(owner + ".")


def private_imports(src, package=PACKAGE):
    """``["module:line: ..."]`` for each private name or private module imported from outside its package."""
    edges, files = import_edges(src, package)
    found = []
    for importer, targets in edges.items():
        for module, name, line in targets:
            parts = module.split(".")
            for i, part in enumerate(parts):  # a private module: its owner is the package that holds it
                if _private(part) and not _inside(importer, ".".join(parts[:i]) if i > 1 else parts[0]):
                    found.append(f"{importer}:{line}: imports the private module {module}")
            if name is not None and _private(name) and not _inside(importer, _owner(module, files)):
                found.append(f"{importer}:{line}: imports the private name {name} of {module}")
    return found


def _closerange_names(tree, package):
    """The names a test file binds to closerange modules or objects by its imports."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names if a.name.split(".")[0] == package}
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == package:
            names |= {a.asname or a.name for a in node.names}
    return names


def private_uses(path, package=PACKAGE):
    """``["path:line: ..."]`` for each private closerange name a test imports, reaches as an attribute of a
    closerange object, or patches by name (``monkeypatch.setattr(module, "_name", ...)``)."""
    tree = ast.parse(Path(path).read_text(), str(path))
    ours = _closerange_names(tree, package)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [f"{path}:{node.lineno}: imports {a.name}" for a in node.names
                      if a.name.split(".")[0] == package and any(_private(p) for p in a.name.split("."))]
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == package:
            found += [f"{path}:{node.lineno}: imports {a.name} from {node.module}" for a in node.names
                      if _private(a.name) or any(_private(p) for p in node.module.split("."))]
        elif isinstance(node, ast.Attribute) and _private(node.attr):
            root = node.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if isinstance(root, ast.Name) and root.id in ours:
                found.append(f"{path}:{node.lineno}: uses {ast.unparse(node)}")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "setattr"
              and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant)
              and isinstance(node.args[1].value, str) and _private(node.args[1].value)):
            target = node.args[0]
            while isinstance(target, ast.Attribute):
                target = target.value
            if isinstance(target, ast.Name) and target.id in ours:
                found.append(f"{path}:{node.lineno}: patches {ast.unparse(node.args[0])}.{node.args[1].value}")
    return found


# ---------------------------------------------------------------- the checks on closerange


def test_no_import_cycle_between_closerange_modules():
    edges, _ = import_edges(SRC)
    assert len(edges) > 50  # the package was read
    assert import_cycles(edges) == []


def test_no_module_over_900_lines():
    assert long_modules(SRC) == []


def test_no_private_name_imported_across_packages():
    assert private_imports(SRC) == []


def test_no_test_uses_a_private_closerange_name():
    files = sorted(p for p in TESTS.rglob("*.py") if p.name != "test_layout.py")
    assert len(files) > 30
    found = [use for path in files for use in private_uses(path)]
    assert found == [], "\n".join(found)


# ---------------------------------------------------------------- the checks find what they look for


def _write(root, files):
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_each_check_finds_its_violation_and_nothing_in_a_clean_package(tmp_path):
    clean = {
        "pkg/__init__.py": "from .a import f\n",
        "pkg/a.py": "from ._util.tools import helper\nfrom .sub import g\n\ndef f():\n    return helper(g())\n",
        "pkg/_util/__init__.py": "", "pkg/_util/tools.py": "def helper(x):\n    return x\n",
        "pkg/sub/__init__.py": "from .b import g\n",
        "pkg/sub/b.py": "from ._private import _h\n\ndef g():\n    return _h()\n",
        "pkg/sub/_private.py": "def _h():\n    return 1\n",
    }
    _write(tmp_path / "clean", clean)
    edges, _ = import_edges(tmp_path / "clean", "pkg")
    assert import_cycles(edges) == [] and private_imports(tmp_path / "clean", "pkg") == []
    assert long_modules(tmp_path / "clean", "pkg") == []
    bad = dict(clean)
    bad["pkg/sub/b.py"] = "from ._private import _h\n\ndef g():\n    from ..a import f\n    return _h()\n"  # a <-> b
    bad["pkg/c.py"] = "from .sub._private import _h\nfrom .sub.b import g as _g\n" + "x = 1\n" * 900
    bad["pkg/d.py"] = "from .a import _secret\n"
    bad["pkg/a.py"] = clean["pkg/a.py"] + "_secret = 2\n"
    _write(tmp_path / "bad", bad)
    edges, _ = import_edges(tmp_path / "bad", "pkg")
    assert import_cycles(edges) == [["pkg.a", "pkg.sub", "pkg.sub.b"]]  # a imports g from sub, which is b's
    found = private_imports(tmp_path / "bad", "pkg")
    assert any(f.startswith("pkg.c:1: imports the private module pkg.sub._private") for f in found)
    assert any(f.startswith("pkg.c:1: imports the private name _h") for f in found)
    assert any(f.startswith("pkg.d:1: imports the private name _secret of pkg.a") for f in found)
    assert len(found) == 3, found  # "g as _g" is a public name, renamed; b's own _private is within its package
    assert [(p.name, n) for p, n in long_modules(tmp_path / "bad", "pkg")] == [("c.py", 902)]
    test = tmp_path / "test_x.py"
    test.write_text("import closerange.orient._kernels\nfrom closerange.io import files\n"
                    "from closerange._util.checks import spread\nfrom closerange.orient.strip import _M, bridge\n"
                    "import numpy\n\ndef test(monkeypatch):\n    files._exchange(1, 2)\n    numpy._private\n"
                    "    monkeypatch.setattr(files, '_exchange', None)\n    monkeypatch.setattr(files, 'public', 1)\n")
    uses = private_uses(test)
    assert sorted(u.split(": ", 1)[1] for u in uses) == sorted([
        "imports closerange.orient._kernels", "imports spread from closerange._util.checks",
        "imports _M from closerange.orient.strip", "uses files._exchange", "patches files._exchange"]), uses
