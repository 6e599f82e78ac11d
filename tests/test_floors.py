"""The floors of the code, read from its import graph (ast): an import goes down a floor or
sideways inside one, never up; no circle (imports inside functions and under ``TYPE_CHECKING``
count); no private name used outside the module that defines it. A failure names the arrow."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("plc_ctrl", "firmware_protocol")

# module prefix -> floor; the longest matching prefix decides
FLOORS = {
    "firmware_protocol": 1, "plc_ctrl": 1, "plc_ctrl.model": 1, "plc_ctrl.config": 1, "plc_ctrl.reader": 1,
    "plc_ctrl.jsonout": 1, "plc_ctrl.paths": 1, "plc_ctrl.busload": 1,
    "plc_ctrl.control": 2,
    "plc_ctrl.sim": 3, "plc_ctrl.io": 3,
    "plc_ctrl.shell": 4,
    "plc_ctrl.commands": 5, "plc_ctrl.__main__": 5,
}
FLOOR_NAMES = {1: "core (model, config, reader, protocol)", 2: "control", 3: "sim and io", 4: "shell", 5: "commands"}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = _modules()
TREES = {m: ast.parse(p.read_text(), str(p)) for m, p in MODULES.items()}


def _owner(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
    if node.level:
        base = base[: len(base) - (node.level - 1)]
        prefix = ".".join(base + ([node.module] if node.module else []))
    else:
        prefix = node.module or ""
    return [f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in MODULES else prefix for a in node.names]


def _edges() -> dict[str, dict[str, int]]:
    """module -> {module it imports: line}, our modules only."""
    edges: dict[str, dict[str, int]] = {m: {} for m in MODULES}
    for m, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for t in _targets(m, node):
                    owner = _owner(t)
                    if owner and owner != m and not m.startswith(owner + "."):
                        edges[m].setdefault(owner, node.lineno)
    return edges


EDGES = _edges()


def floor_of(module: str) -> int:
    best = max((p for p in FLOORS if module == p or module.startswith(p + ".")), key=len)
    return FLOORS[best]


def _where(m: str, line: int) -> str:
    return f"{MODULES[m].relative_to(ROOT)}:{line}"


def test_every_module_has_a_floor():
    assert {m: floor_of(m) for m in MODULES if floor_of(m) is None} == {}
    assert floor_of("plc_ctrl.shell.session") == 4 and floor_of("plc_ctrl.busload") == 1


def up_arrows(edges: dict[str, dict[str, int]]) -> list[tuple[str, str, int]]:
    return [(m, t, line) for m, targets in edges.items() for t, line in targets.items() if floor_of(t) > floor_of(m)]


def test_no_import_goes_up_a_floor():
    up = [f"{_where(m, line)}: {m} (floor {floor_of(m)}, {FLOOR_NAMES[floor_of(m)]}) imports {t} "
          f"(floor {floor_of(t)}, {FLOOR_NAMES[floor_of(t)]})" for m, t, line in up_arrows(EDGES)]
    assert up == [], "\n".join(up)


def cycles(edges: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, {})))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_no_import_circle():
    described = []
    for comp in cycles(EDGES):
        arrows = [f"{_where(m, line)}: {m} -> {t}" for m in comp for t, line in EDGES[m].items() if t in comp]
        described.append(f"a circle of {len(comp)} modules:\n  " + "\n  ".join(arrows))
    assert described == [], "\n".join(described)


def _private_names_defined() -> dict[str, set[str]]:
    """Private name -> the modules that define it (module level, class bodies, ``self._x = ``)."""
    out: dict[str, set[str]] = {}

    def add(name: str, m: str) -> None:
        if name.startswith("_") and not name.startswith("__"):
            out.setdefault(name, set()).add(m)

    for m, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                add(node.name, m)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                add(node.id, m)
            elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)
                  and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                add(node.attr, m)
        if MODULES[m].name != "__init__.py" and MODULES[m].stem.startswith("_"):
            add(MODULES[m].stem, m)
    return out


def _package_of(m: str) -> str:
    return m if MODULES[m].name == "__init__.py" else m.rpartition(".")[0]


def test_no_private_name_is_used_outside_its_module():
    defined = _private_names_defined()
    found = []
    for m, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        source = _owner(_targets(m, node)[0]) or ""
                        own_private_module = source.endswith("." + a.name) and _package_of(m) == source.rpartition(".")[0]
                        if not own_private_module:
                            found.append(f"{_where(m, node.lineno)}: imports {a.name} from {node.module}")
            elif isinstance(node, ast.Attribute) and node.attr in defined and m not in defined[node.attr]:
                if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                    found.append(f"{_where(m, node.lineno)}: {ast.unparse(node)} (private to "
                                 f"{', '.join(sorted(defined[node.attr]))})")
    assert found == [], "\n".join(found)


def test_the_checks_find_what_they_are_for():
    graph = {"plc_ctrl.control.a": {"plc_ctrl.control.b": 1}, "plc_ctrl.control.b": {"plc_ctrl.model.c": 2},
             "plc_ctrl.model.c": {"plc_ctrl.control.a": 3, "plc_ctrl.jsonout": 4}, "plc_ctrl.jsonout": {}}
    assert cycles(graph) == [["plc_ctrl.control.a", "plc_ctrl.control.b", "plc_ctrl.model.c"]]
    assert up_arrows(graph) == [("plc_ctrl.model.c", "plc_ctrl.control.a", 3)]
    del graph["plc_ctrl.model.c"]["plc_ctrl.control.a"]
    assert cycles(graph) == [] and up_arrows(graph) == []
