"""The house rules of docs/architecture.md, read from the code: imports go one way (no circle, no
function-local import, the engine never imports the app) and no source file is over 600 lines."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("taichi_quantum", "scenes")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path):
    """(imported module, whether the import is inside a function) for every import of ``path``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    functions = [node for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]
    local = {id(node) for fn in functions for node in ast.walk(fn) if isinstance(node, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, id(node) in local
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # "from . import x" imports the module x (its package is already being imported)
            names = [f"{target}.{alias.name}" for alias in node.names]
            yield from ((name, id(node) in local) for name in names)
            yield target, id(node) in local, names


def _graph():
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {_module_name(p): p for p in files}
    edges = {name: set() for name in modules}
    local = []
    for name, path in modules.items():
        for target, inside, *submodules in _imports(path):
            if submodules and any(sub in modules for sub in submodules[0]):
                continue
            if target in modules and target != name:
                edges[name].add(target)
                if inside:
                    local.append(f"{name} -> {target}")
    return modules, edges, local


def test_no_import_circle_and_no_local_import():
    modules, edges, local = _graph()
    assert not local, f"function-local imports of the project: {local}"
    state = {}

    def visit(node, stack):
        state[node] = "open"
        for nxt in edges[node]:
            if state.get(nxt) == "open":
                raise AssertionError(f"import circle: {' -> '.join(stack[stack.index(nxt):] + [nxt])}")
            if nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for name in sorted(modules):
        if name not in state:
            visit(name, [name])


def test_engine_never_imports_the_scenes():
    _, edges, _ = _graph()
    bad = [f"{a} -> {b}" for a, targets in edges.items() if a.startswith("taichi_quantum")
           for b in targets if b.startswith("scenes")]
    assert not bad


def test_no_source_file_over_600_lines():
    long = {str(p.relative_to(ROOT)): n for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 600}
    assert not long
