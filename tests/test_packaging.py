"""What gets installed: the engine and the explorer under a name of its own, and nothing else."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXPLORER_IMPORTS = {"viser", "colonslam_explorer", "explorer"}


def imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            roots.add(node.module.split(".")[0])
    return roots


def test_engine_never_imports_the_explorer_or_viser():
    offenders = {str(p.relative_to(REPO)): sorted(imported_roots(p) & EXPLORER_IMPORTS)
                 for p in (REPO / "colonslam").rglob("*.py")}
    assert {f: i for f, i in offenders.items() if i} == {}
    # the CLI reaches the explorer only by name, when its subcommand runs
    cli = (REPO / "colonslam" / "cli.py").read_text()
    assert '"colonslam_explorer.command:explore_command"' in cli


def test_explorer_never_imports_itself_by_the_folder_name():
    for path in (REPO / "explorer").glob("*.py"):
        assert "explorer" not in imported_roots(path), path.name


def test_wheel_holds_the_engine_and_colonslam_explorer_only(tmp_path):
    source = tmp_path / "source"  # a copy: setuptools writes build/ and egg-info into the tree it builds
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(REPO / name, source / name)
    for name in ("colonslam", "explorer", "tests", "tools", "bench"):
        shutil.copytree(REPO / name, source / name, ignore=ignore)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    str(source), "-w", str(tmp_path)], check=True, cwd=tmp_path, capture_output=True)
    wheel = next(tmp_path.glob("colonslam-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    roots = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert roots == {"colonslam", "colonslam_explorer"}
    explorer = {n.split("/")[1] for n in names if n.startswith("colonslam_explorer/")}
    assert {"app.py", "command.py", "access.py", "__init__.py", "snapshot_template.html"} <= explorer
    assert not explorer & {"synthetic.py", "screenshot.py", "explorer_synthetic.py"}
    assert not any(n.split("/")[-1].startswith(("test_", "conftest")) for n in names)
