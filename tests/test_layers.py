"""The house rules of docs/architecture.md, read from the code: imports go one way (no circle, no
function-local import, the engine never imports the app, nothing imports from a floor above it on
the floor diagram, which places every module) and no source file is over 600 lines."""
import ast
import re
from pathlib import Path

from taichi_quantum.integrators import REGISTRY

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("taichi_quantum", "scenes")
ARCHITECTURE = ROOT / "docs" / "architecture.md"
#: The diagram's one phrase that names modules: the integrators' own files (those of tq.INTEGRATORS).
PHRASES = {"one file per integrator": sorted({cls.__module__.rpartition(".")[2] for cls in REGISTRY.values()})}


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


def _diagram() -> list[tuple[int, str]]:
    """(floor, text) of each row of the floor diagram (its first code block with ``floor N`` rows;
    an indented line continues the row above)."""
    block = re.search(r"```\n(floor \d.*?)```", ARCHITECTURE.read_text(), re.S)
    assert block, f"no floor diagram in {ARCHITECTURE}"
    rows = []
    for line in block.group(1).splitlines():
        if m := re.match(r"floor (\d+)\s(.*)", line):
            rows.append((int(m.group(1)), m.group(2)))
        elif line.strip():
            assert line[0] == " " and rows, f"not a floor row: {line!r}"
            rows[-1] = (rows[-1][0], f"{rows[-1][1]} {line.strip()}")
    return rows


def _floors(modules) -> tuple[dict, list]:
    """module -> floor as the diagram draws it, and the diagram's names that are not modules.

    On a row, a bare name is a module of ``taichi_quantum``; ``pkg/`` alone puts the whole package
    there; ``pkg/ (a b, c)`` or ``pkg/ a b ...`` (bare names to the end of the row) put the package
    and exactly the modules named (the list must be complete, or a module is left off the diagram)."""
    floors, unknown = {}, []

    def place(module, floor):
        if module not in modules:
            unknown.append(module)
        elif floors.setdefault(module, floor) != floor:
            unknown.append(f"{module} (on floors {floors[module]} and {floor})")

    for floor, text in _diagram():
        package = "taichi_quantum"
        for m in re.finditer(r"(?P<pkg>\w+)/(?:\s*\((?P<list>[^)]*)\))?|(?P<name>\w+)", text):
            if m.group("name"):
                place(f"{package}.{m.group('name')}", floor)
                continue
            pkg = f"taichi_quantum.{m.group('pkg')}"
            pkg = pkg if pkg in modules else m.group("pkg")
            place(pkg, floor)
            if m.group("list") is not None:
                for item in m.group("list").split(","):
                    for name in PHRASES.get(" ".join(item.split()), item.split()):
                        place(f"{pkg}.{name}", floor)
            elif re.match(r"\s+\w+\b(?!/)", text[m.end():]):
                package = pkg  # the bare names that follow are this package's
            else:
                for module in modules:
                    if module.startswith(pkg + "."):
                        place(module, floor)
    return floors, unknown


def test_the_floor_diagram_places_every_module():
    """Every module of the engine and the app is on exactly one floor of docs/architecture.md, and
    every name there is a module (the tq facade, taichi_quantum/__init__.py, stands on the floor of
    what it re-exports)."""
    modules, _, _ = _graph()
    floors, unknown = _floors(modules)
    assert not unknown, f"on the floor diagram but not a module (or twice): {unknown}"
    missing = sorted(set(modules) - set(floors) - {"taichi_quantum"})
    assert not missing, f"modules missing from the floor diagram of docs/architecture.md: {missing}"


def test_imports_never_go_up_a_floor():
    modules, edges, _ = _graph()
    floors, _ = _floors(modules)
    floors["taichi_quantum"] = max(floors.get(b, 0) for b in edges["taichi_quantum"])
    up = [f"{a} (floor {floors[a]}) -> {b} (floor {floors[b]})" for a in sorted(edges) for b in sorted(edges[a])
          if a in floors and b in floors and floors[b] > floors[a]]
    assert not up, f"imports from a floor above (docs/architecture.md): {up}"
