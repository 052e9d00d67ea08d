"""The layout shows the architecture: import paths are file paths, and the kernels' wrappers in
``ops`` know nothing of the tracker that uses them."""

import ast
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "host" / "mhtrack"


def _imports(path: Path) -> set[str]:
    """The mhtrack modules a file imports (``from mhtrack.x import y`` gives ``mhtrack.x``)."""
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n == "mhtrack" or n.startswith("mhtrack.")}


def _is_module(name: str) -> bool:
    parts = name.split(".")[1:]
    if parts[:1] in (["kernels"], ["configs"]):  # data packages mapped from the top level
        return True
    base = PACKAGE.joinpath(*parts) if parts else PACKAGE
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def test_every_import_path_is_a_file_path():
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 30
    missing = {(str(f.relative_to(REPO)), name) for f in files for name in _imports(f) if not _is_module(name)}
    assert not missing


def test_ops_do_not_import_the_tracker():
    offenders = {(f.name, name) for f in (PACKAGE / "ops").glob("*.py") for name in _imports(f)
                 if name.startswith("mhtrack.tracking")}
    assert not offenders


def test_the_device_and_the_reference_observers_are_observers():
    from mhtrack.pipeline import DeviceObserver
    from mhtrack.tracking.observer import Observer
    from reference.tracking import ReferenceObserver
    methods = [m for m in vars(Observer) if not m.startswith("_")]
    assert len(methods) == 10
    for cls in (DeviceObserver, ReferenceObserver):
        assert all(callable(getattr(cls, m, None)) for m in methods), cls
