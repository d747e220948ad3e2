"""The import structure the architecture promises (docs/architecture.md): every import, function-local ones
included, goes down the layer order the document's table gives; library modules never import a command
module; no two modules import each other."""
import ast
import math
import re
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    found = {}
    for folder, package in (("colonslam", "colonslam"), ("explorer", "colonslam_explorer")):
        for path in (ROOT / folder).rglob("*.py"):
            parts = [package, *path.relative_to(ROOT / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return {n for n in names if n in known and n != name}


def _graph() -> dict[str, set[str]]:
    known = _modules()
    return {name: _imports(name, path, known) for name, path in known.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles: strongly connected components of more than one module, each sorted."""
    digraph = nx.DiGraph([(a, b) for a, targets in graph.items() for b in targets])
    return sorted(sorted(c) for c in nx.strongly_connected_components(digraph) if len(c) > 1)


def test_cycle_finder_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    assert _cycles(_graph()) == []


# The command layer: ``colonslam.commands`` and the explorer's own entry; everything else is library.
COMMAND_MODULES = ("colonslam.commands", "colonslam_explorer.command")


def _is_command(module: str) -> bool:
    return any(module == c or module.startswith(c + ".") for c in COMMAND_MODULES)


def test_no_library_module_imports_a_command_module():
    graph = _graph()
    assert "colonslam.commands.run" in graph, "the module walk found no command modules"
    offenders = sorted((module, imported) for module, imports in graph.items() for imported in imports
                       if _is_command(imported) and not _is_command(module))
    assert offenders == []


def unit(module: str) -> str:
    """The layer table's unit of a module: its package under ``colonslam`` (``topo``), a top-level module
    (``errors``), ``colonslam`` for the package root, ``explorer`` for ``colonslam_explorer``."""
    parts = module.split(".")
    if parts[0] == "colonslam_explorer":
        return "explorer"
    return parts[1] if len(parts) > 1 else "colonslam"


def layer_table(text: str) -> dict[str, int]:
    """unit -> layer from the rows ``| N | `a`, `b` | why |`` under the heading ``## Layers``."""
    section = text.split("\n## Layers", 1)[1].split("\n## ", 1)[0]
    layers: dict[str, int] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].isdigit():
            for name in re.findall(r"`([^`]+)`", cells[1]):
                assert name not in layers, f"{name} is in two layers"
                layers[name] = int(cells[0])
    return layers


def upward_edges(graph: dict[str, set[str]], layers: dict[str, int]) -> list[tuple[str, str]]:
    """Imports from a module into a unit of a higher layer, and any import where either side has no layer."""
    return sorted((module, imported) for module, imports in graph.items() for imported in imports
                  if layers.get(unit(imported), math.inf) > layers.get(unit(module), -1))


def test_the_layer_table_places_every_package():
    layers = layer_table(DOC.read_text())
    assert {"errors", "io", "topo", "batch", "commands", "cli"} <= set(layers)
    unplaced = sorted({unit(m) for m in _graph()} - set(layers))
    assert unplaced == [], "a package or top-level module that docs/architecture.md's layer table does not name"
    assert sorted(set(layers) - {unit(m) for m in _graph()}) == [], "the layer table names a unit that is not there"


def test_no_import_goes_up_the_layers():
    assert upward_edges(_graph(), layer_table(DOC.read_text())) == []


def test_the_layer_check_sees_an_upward_import():
    layers = {"errors": 0, "topo": 4, "evaluation": 6, "commands": 11}
    graph = {"colonslam.topo.slam": {"colonslam.errors", "colonslam.evaluation.metrics"},
             "colonslam.evaluation.metrics": {"colonslam.topo.map"},
             "colonslam.errors": set(), "colonslam.newpackage.x": {"colonslam.errors"},
             "colonslam.commands.run": {"colonslam.topo.slam"}}
    assert upward_edges(graph, layers) == [("colonslam.newpackage.x", "colonslam.errors"),
                                           ("colonslam.topo.slam", "colonslam.evaluation.metrics")]
    text = "x\n## Layers\n| layer | units | why |\n|---|---|---|\n| 0 | `errors`, `threads` | a |\n| 4 | `topo` | b |\n"
    assert layer_table(text) == {"errors": 0, "threads": 0, "topo": 4}


def test_imports_inside_functions_count(tmp_path):
    path = tmp_path / "mod.py"
    path.write_text("def f():\n    from colonslam.evaluation import maps\n    import colonslam.topo.slam\n\n\n"
                    "class C:\n    def g(self):\n        from ..io.atomic import atomic_write_text\n")
    known = {"colonslam.evaluation.maps": Path(), "colonslam.topo.slam": Path(), "colonslam.io.atomic": Path()}
    found = _imports("colonslam.topo.mod", path, known)
    assert found == {"colonslam.evaluation.maps", "colonslam.topo.slam", "colonslam.io.atomic"}


# docs/architecture.md names modules and functions; a newcomer follows them, so each must exist.
DOC = ROOT / "docs" / "architecture.md"


def _defined(path: Path) -> dict[str, set[str]]:
    """Top-level names of a module (functions, classes, assignments), each class with its own names."""
    names: dict[str, set[str]] = {}
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names[node.name] = {n.name for n in node.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))} | {
                t.id for n in node.body if isinstance(n, (ast.Assign, ast.AnnAssign))
                for t in (n.targets if isinstance(n, ast.Assign) else [n.target]) if isinstance(t, ast.Name)}
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names.update({t.id: set() for t in ast.walk(target) if isinstance(t, ast.Name)})
    return names


def _resolves(name: str, files: list[Path]) -> bool:
    head, _, member = name.partition(".")
    for path in files:
        defined = _defined(path)
        if head in defined and (not member or member in defined[head]):
            return True
    return False


def _table_rows(text: str) -> list[tuple[str, list[str], list[str]]]:
    """(concept, files, names) of each row of the concept table: ``| concept | `a/b.py`, `c.py` | `f`, `C.m` |``;
    a bare file name lives in the folder of the row's first path."""
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 3 or not cells[1].startswith("`colonslam/"):
            continue
        files, folder = [], None
        for token in re.findall(r"`([^`]+)`", cells[1]):
            folder = Path(token).parent if "/" in token else folder
            files.append(token if "/" in token else str(folder / token))
        rows.append((cells[0], files, re.findall(r"`([^`]+)`", cells[2])))
    return rows


def test_the_architecture_table_names_only_what_exists():
    rows = _table_rows(DOC.read_text())
    assert len(rows) >= 25, "the concept table was not found in docs/architecture.md"
    missing_files = [(concept, f) for concept, files, _ in rows for f in files if not (ROOT / f).is_file()]
    assert missing_files == []
    unresolved = [(concept, name) for concept, files, names in rows for name in names
                  if not _resolves(name, [ROOT / f for f in files])]
    assert unresolved == []


def test_the_architecture_doc_names_only_modules_that_exist():
    text = DOC.read_text()
    sources = {p.name for folder in ("colonslam", "explorer", "tests", "bench", "tools") for p in (ROOT / folder).rglob("*.py")}
    assert sorted({m for m in re.findall(r"\b(\w+\.py)\b", text) if m not in sources}) == []
    for dotted in re.findall(r"`(colonslam\.[\w.]+)`", text):
        module, _, attr = dotted.rpartition(".")
        path = ROOT / (module.replace(".", "/") + ".py")
        assert path.is_file() and attr in _defined(path), dotted


def test_the_table_check_sees_a_name_that_does_not_exist():
    (concept, files, names), = _table_rows("| ground truth | `colonslam/sim/groundtruth.py` | `overlap_matrix`, "
                                           "`labels_from_places` |")
    assert files == ["colonslam/sim/groundtruth.py"] and names == ["overlap_matrix", "labels_from_places"]
    assert not _resolves("overlap_matrix", [ROOT / files[0]]) and _resolves("labels_from_places", [ROOT / files[0]])
    assert _resolves("ColonSLAM.process", [ROOT / "colonslam/topo/slam.py"])
    assert not _resolves("ColonSLAM.nothing", [ROOT / "colonslam/topo/slam.py"])
