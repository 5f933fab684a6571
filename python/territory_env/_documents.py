"""The documents the package takes (scenarios, policy files): a path to a file, the JSON text
itself, or the document as a dict, read here once into the JSON text the core parses.

It imports nothing else of the package, so every module can use it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from typing import Any

from . import _core


def read_document(doc: Any, what: str) -> str:
    """The JSON text of `doc`: a dict, a path (a `PathLike`, or a string naming a file), or the
    text itself (any other string: a built-in scenario's name passes through too)."""
    if isinstance(doc, Mapping):
        return json.dumps(doc)
    if isinstance(doc, os.PathLike) or (isinstance(doc, str) and os.path.isfile(doc)):
        with open(doc, encoding="utf-8") as f:
            return f.read()
    if isinstance(doc, str):
        return doc
    raise TypeError(f"{what}: a file, JSON text or a dict, not {type(doc).__name__}")


def scenario_json(scenario: Any, set: Mapping[str, Any] | Iterable[str] | None) -> str:
    """The checked scenario document (JSON) of a built-in name, a file, JSON text or a dict,
    with `set`'s edits by path."""
    text = read_document(scenario, "scenario (a built-in name)")
    return _core.load_scenario(text, overrides(set))


def overrides(set: Mapping[str, Any] | Iterable[str] | None) -> list[str]:
    """`path=value` edits, as the CLI's `--set`, from a dict or strings."""
    if set is None:
        return []
    if isinstance(set, Mapping):
        return [f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in set.items()]
    return [str(s) for s in set]
