"""The layout shows the architecture: import paths are file paths, the kernels' wrappers in
``ops`` know nothing of the tracker that uses them, and the library nothing of the applications
built on it. And the package's text files are UTF-8."""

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


def _text_without_encoding(path: Path) -> list[str]:
    """The calls in a file that open, read or write a text file without naming its encoding."""
    calls = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
        if name not in ("open", "read_text", "write_text") or any(k.arg == "encoding" for k in node.keywords):
            continue
        if name == "open":
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "os":
                continue  # a file descriptor, no text
            modes = node.args[1 if isinstance(f, ast.Name) else 0:][:1] + [k.value for k in node.keywords
                                                                            if k.arg == "mode"]
            if modes and isinstance(modes[0], ast.Constant) and "b" in str(modes[0].value):
                continue
        calls.append(f"{path.relative_to(REPO)}:{node.lineno}: {ast.unparse(node)[:80]}")
    return calls


def test_text_files_are_opened_as_utf8():
    """Without an encoding, Python reads and writes text in the locale's: a RUN/config.toml or a
    scenario.toml with a non-ASCII name is then not UTF-8 (which TOML requires) in a Latin-1
    locale, and raises UnicodeEncodeError in an ASCII one."""
    assert [call for f in sorted(PACKAGE.rglob("*.py")) for call in _text_without_encoding(f)] == []


def test_every_import_path_is_a_file_path():
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 30
    missing = {(str(f.relative_to(REPO)), name) for f in files for name in _imports(f) if not _is_module(name)}
    assert not missing


def test_ops_do_not_import_the_tracker():
    offenders = {(f.name, name) for f in (PACKAGE / "ops").glob("*.py") for name in _imports(f)
                 if name.startswith("mhtrack.tracking")}
    assert not offenders


def test_the_library_does_not_import_the_applications():
    """The applications (mhtrack.apps: the command, track, demo, detect, the 5.5 experiment) are
    built on the library; nothing outside them imports them."""
    library = [f for f in PACKAGE.rglob("*.py") if (PACKAGE / "apps") not in f.parents]
    offenders = {(str(f.relative_to(PACKAGE)), name) for f in library for name in _imports(f)
                 if name.startswith("mhtrack.apps") and f.name != "__main__.py"}
    assert not offenders


def test_the_device_and_the_reference_observers_are_observers():
    from mhtrack.pipeline import DeviceObserver
    from mhtrack.tracking.observer import Observer
    from reference.tracking import ReferenceObserver
    methods = [m for m in vars(Observer) if not m.startswith("_")]
    assert len(methods) == 10
    for cls in (DeviceObserver, ReferenceObserver):
        assert all(callable(getattr(cls, m, None)) for m in methods), cls
