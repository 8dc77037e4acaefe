"""The layering of ``docs/ARCHITECTURE.md`` holds: no package imports one above it, no cycle.

The layers are read from the ``layers`` block of the architecture document (one layer a line, lowest
first); every ``import`` of ``src/panos`` is read from the source (``ast``: module level, inside
functions and under ``TYPE_CHECKING`` alike, nothing is executed). A module of a package may import
its own package and the packages of lower layers only, so two packages of one layer never import
each other and no import cycle between packages can form. The checks themselves are tested on
synthetic graphs below, so a broken check cannot pass silently.
"""

from __future__ import annotations

import ast
import re
import symtable
from collections.abc import Iterable, Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "panos"
ARCHITECTURE = ROOT / "docs" / "ARCHITECTURE.md"

Edge = tuple[str, str, str]  # (importing unit, imported unit, "module -> module" for the message)


def read_layers(text: str) -> list[list[str]]:
    """The units of each layer, lowest first, from the fenced ``layers`` block of ``text``."""
    block = re.search(r"^```layers\n(.*?)^```", text, re.S | re.M)
    assert block, "no ```layers block"
    layers = []
    for line in block.group(1).splitlines():
        names = line.split("#", 1)[0].split()
        if names:
            layers.append(names)
    return layers


def unit_of(module: str) -> str:
    """``panos.data.store`` → ``data``; ``panos.config`` → ``config``; ``panos`` → ``panos``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def source_of(name: str) -> Path | None:
    """The file of a module of ``src/panos`` (None: not one)."""
    parts = name.split(".")
    if parts[0] != "panos":
        return None
    base = SRC.joinpath(*parts[1:])
    candidates = (
        [base / "__init__.py"] if len(parts) == 1 else [base.with_suffix(".py"), base / "__init__.py"]
    )
    return next((p for p in candidates if p.is_file()), None)


def is_panos(name: str) -> bool:
    return name == "panos" or name.startswith("panos.")


def imported_modules(path: Path, module: str, top_level_only: bool = False) -> set[str]:
    """Every module ``path`` imports (relative imports resolved against ``module``; ``from P import
    name`` gives ``P.name`` where that is a module of ``src/panos``, else ``P``).

    ``top_level_only``: what importing the module runs (its own statements, not its functions', and
    not its ``TYPE_CHECKING`` block).
    """
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = _top_level(tree.body) if top_level_only else ast.walk(tree)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out |= {f"{base}.{a.name}" if source_of(f"{base}.{a.name}") else base for a in node.names}
    return out


def _top_level(body: list[ast.stmt]) -> Iterable[ast.AST]:
    for stmt in body:
        if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test):
            yield from _top_level(stmt.orelse)
        elif isinstance(stmt, ast.If):
            yield from _top_level([*stmt.body, *stmt.orelse])
        elif isinstance(stmt, ast.Try):
            handlers = [s for h in stmt.handlers for s in h.body]
            yield from _top_level([*stmt.body, *handlers, *stmt.orelse, *stmt.finalbody])
        else:
            yield stmt


def import_edges() -> list[Edge]:
    """(unit, imported unit, detail) of every import between two units of ``src/panos``."""
    edges = []
    for path in sorted(SRC.rglob("*.py")):
        module = module_name(path)
        for target in sorted(m for m in imported_modules(path, module) if is_panos(m)):
            if unit_of(module) != unit_of(target):
                edges.append((unit_of(module), unit_of(target), f"{module} -> {target}"))
    return edges


def layering_violations(edges: Iterable[Edge], layers: list[list[str]]) -> list[str]:
    """Imports of a unit not in a lower layer than the importer's (or of a unit no layer lists)."""
    level = {name: i for i, layer in enumerate(layers) for name in layer}
    out = []
    for source, target, detail in edges:
        if source not in level or target not in level:
            missing = source if source not in level else target
            out.append(f"{detail}: {missing!r} is in no layer of docs/ARCHITECTURE.md")
        elif level[target] >= level[source]:
            where = "the same layer as" if level[target] == level[source] else "a higher layer than"
            out.append(f"{detail}: {target} is in {where} {source}")
    return out


def unit_cycles(edges: Iterable[Edge]) -> list[list[str]]:
    """The import cycles between units: strongly connected components of more than one unit."""
    graph: dict[str, set[str]] = {}
    for source, target, _ in edges:
        graph.setdefault(source, set()).add(target)
        graph.setdefault(target, set())
    return sorted(sorted(c) for c in _components(graph) if len(c) > 1)


def _components(graph: Mapping[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                component.add(member)
                if member == node:
                    break
            out.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return out


def import_closure(module: str) -> set[str]:
    """Every module that importing ``module`` loads (module-level imports, transitively)."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:k]) for k in range(1, len(parts)))  # its packages run first
        path = source_of(name)
        if path is not None:
            todo.extend(imported_modules(path, name, top_level_only=True))
    return seen


def relayed_names(source: str, filename: str) -> set[str]:
    """Names a module binds at its top level only by importing them (``from m import x``, ``import
    m as x``, in any block): what another module would get from it second-hand."""
    table = symtable.symtable(source, filename, "exec")
    return {s.get_name() for s in table.get_symbols() if s.is_imported() and not s.is_assigned()}


def passed_through_imports(package: Path = SRC, elsewhere: Iterable[Path] = ()) -> list[str]:
    """``from panos.M import name`` anywhere under ``package`` (and the folders ``elsewhere``) where
    ``M`` is a plain module (not a package ``__init__``, whose re-exports are its interface) that only
    imports ``name`` itself: the reader who follows the import lands in a relay, not the home."""
    relays = {
        ".".join(path.relative_to(package.parent).with_suffix("").parts): relayed_names(
            path.read_text(encoding="utf-8"), str(path)
        )
        for path in sorted(package.rglob("*.py"))
        if path.name != "__init__.py"
    }
    out = []
    for folder in (package, *elsewhere):
        for path in sorted(folder.rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not (isinstance(node, ast.ImportFrom) and node.module and not node.level):
                    continue
                where = path.relative_to(folder.parent)
                out += [
                    f"{where} imports {a.name} through {node.module}"
                    for a in node.names
                    if a.name in relays.get(node.module, set())
                ]
    return out


# -- the checks on the code --------------------------------------------------------------------------


def test_every_import_follows_the_documented_layering() -> None:
    layers = read_layers(ARCHITECTURE.read_text(encoding="utf-8"))
    units = {unit_of(module_name(p)) for p in SRC.rglob("*.py")}
    listed = {name for layer in layers for name in layer}
    assert units <= listed, f"units in no layer of docs/ARCHITECTURE.md: {sorted(units - listed)}"
    assert layering_violations(import_edges(), layers) == []


def test_no_import_cycle_between_packages() -> None:
    assert unit_cycles(import_edges()) == []


def test_every_imported_name_is_imported_from_its_home() -> None:
    assert passed_through_imports(SRC, [ROOT / "tests", ROOT / "benchmarks"]) == []


def test_the_robot_side_bundle_loader_loads_no_training_code() -> None:
    for module in ("panos.runtime.bundle", "panos.runtime.factory", "panos.runtime.cli"):
        loaded = import_closure(module)
        training = sorted(m for m in loaded if m.startswith(("panos.train", "panos.runtime.export", "torch")))
        assert training == [], f"importing {module} loads {training}"


# -- the checks, on synthetic graphs -----------------------------------------------------------------


def test_the_checks_find_an_upward_import_a_same_layer_import_and_a_cycle() -> None:
    layers = read_layers("intro\n```layers\nbase  # comment\na b\nc\n```\n")
    assert layers == [["base"], ["a", "b"], ["c"]]
    ok = [("c", "a", "c.x -> a.y"), ("a", "base", "a.y -> base")]
    assert layering_violations(ok, layers) == [] and unit_cycles(ok) == []
    up = [("a", "c", "a.y -> c.z")]
    assert layering_violations(up, layers) == ["a.y -> c.z: c is in a higher layer than a"]
    side = [("a", "b", "a.y -> b.w")]
    assert layering_violations(side, layers) == ["a.y -> b.w: b is in the same layer as a"]
    unknown = [("c", "d", "c.z -> d.q")]
    assert "'d' is in no layer" in layering_violations(unknown, layers)[0]
    cycle = [("a", "c", ""), ("c", "b", ""), ("b", "a", ""), ("c", "base", "")]
    assert unit_cycles(cycle) == [["a", "b", "c"]]


def test_imports_are_read_from_functions_and_type_checking_blocks_too(tmp_path: Path) -> None:
    path = tmp_path / "m.py"
    path.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from panos.train.data import SequenceData\n"
        "def f():\n    import panos.sim.runner\n"
        "from panos.data import store\n"
        "from . import model\n",
        encoding="utf-8",
    )
    found = imported_modules(path, "panos.hazard.m")
    assert {"panos.train.data", "panos.sim.runner", "panos.data.store", "panos.hazard.model"} <= found
    top = imported_modules(path, "panos.hazard.m", top_level_only=True)
    assert "panos.train.data" not in top and "panos.sim.runner" not in top and "panos.data.store" in top


def test_the_relay_check_finds_a_name_imported_through_a_module_that_only_imports_it(tmp_path: Path) -> None:
    pkg = tmp_path / "panos"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "home.py": "TOPIC = '/x'\nOTHER = 1\n",
        # binds TOPIC and OTHER only by importing them (one under an alias, one in a block); uses
        # TOPIC in a function whose local of that name is not a module binding
        "relay.py": (
            "from panos.home import TOPIC\n"
            "try:\n    import panos.home as home_alias\nexcept ImportError:\n    pass\n"
            "if True:\n    from panos.home import OTHER\n"
            "TYPES = {TOPIC: 'T'}\n"
            "def f():\n    TOPIC = 2\n    return TOPIC\n"
        ),
        # imports a name and then defines its own: its home now
        "own.py": "from panos.home import OTHER\nOTHER = 2\n",
        "__init__.py": "from panos.home import TOPIC\n",  # a package's interface: allowed
        "sub/user.py": (
            "from panos.relay import TOPIC, TYPES\n"
            "from panos.relay import home_alias, OTHER\n"
            "from panos.own import OTHER as MINE\n"
            "from panos import TOPIC as T2\n"
            "def g():\n    from panos.relay import TOPIC\n"
        ),
    }
    for name, text in files.items():
        (pkg / name).write_text(text, encoding="utf-8")
    found = passed_through_imports(pkg)
    assert sorted(found) == sorted(
        [
            "panos/sub/user.py imports TOPIC through panos.relay",
            "panos/sub/user.py imports home_alias through panos.relay",
            "panos/sub/user.py imports OTHER through panos.relay",
            "panos/sub/user.py imports TOPIC through panos.relay",  # the one inside g()
        ]
    )
