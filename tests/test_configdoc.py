"""docs/configuration.md is generated from the declarations in mhtrack.config and kept current."""

import collections
import dataclasses
import re
import subprocess
import sys
import typing

from conftest import REPO
from mhtrack import configdoc
from mhtrack.config import Config, describe_keys

DOC = REPO / "docs" / "configuration.md"
REGENERATE = "run `python -m mhtrack.configdoc > docs/configuration.md`"


def _declared():
    """Every declared key, walked here independently of configdoc: the keys describe_keys lists,
    and the keys of the entries of arrays of tables (fusion.rule, server.zone)."""
    keys = [key for key, *_ in describe_keys()]

    def records(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp, name = hints[f.name], f.metadata.get("toml_key") or f.name
            if dataclasses.is_dataclass(tp):
                records(tp, f"{prefix}{name}.")
            elif typing.get_origin(tp) is tuple and dataclasses.is_dataclass(typing.get_args(tp)[0]):
                item = typing.get_args(tp)[0]
                keys.extend(f"{prefix}{name}.{g.metadata.get('toml_key') or g.name}"
                            for g in dataclasses.fields(item))

    records(Config, "")
    return keys


def _documented(text):
    """(section, key) of every table row, the section taken from the heading above it."""
    rows, section = [], None
    for line in text.splitlines():
        heading = re.match(r"^#{2,3} \*\*\[\[?([a-z0-9_.]+)\]\]?\*\*$", line)
        if heading:
            section = heading.group(1)
            continue
        row = re.match(r"^\| `([a-z0-9_]+)` \|", line)
        if row and section:
            rows.append(f"{section}.{row.group(1)}")
    return rows


def test_committed_configuration_md_is_current():
    assert DOC.is_file(), f"docs/configuration.md is missing: {REGENERATE}"
    assert DOC.read_text() == configdoc.configuration_markdown(), \
        f"docs/configuration.md differs from the declarations in host/mhtrack/config.py: {REGENERATE}"


def test_every_declared_key_appears_exactly_once():
    declared = _declared()
    assert sorted(declared) == sorted(configdoc.declared_keys())
    counts = collections.Counter(_documented(configdoc.configuration_markdown()))
    for key in declared:
        assert counts[key] == 1, f"{key}: {counts[key]} rows in the generated reference"
    assert set(counts) == set(declared), sorted(set(counts) - set(declared))


def test_user_keys_are_declared_and_marked():
    declared = set(_declared())
    assert configdoc.USER_KEYS <= declared, \
        f"USER_KEYS names undeclared keys {sorted(configdoc.USER_KEYS - declared)}: update mhtrack/configdoc.py"
    text = configdoc.configuration_markdown()
    marked = [line for line in text.splitlines() if re.match(rf"^\| `[a-z0-9_]+` \| {configdoc.MARK} \|", line)]
    assert len(marked) == len(configdoc.USER_KEYS)


def test_module_prints_the_reference():
    run = subprocess.run([sys.executable, "-m", "mhtrack.configdoc"], capture_output=True, text=True, check=True)
    assert run.stdout == configdoc.configuration_markdown()
