"""The source tree itself: no module defines a top-level function or class twice (the
later definition silently wins; two merged branches once each added a ``_seconds``)."""
import ast
import collections
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = sorted(p for folder in ("src", "bench", "tools", "tests") for p in (ROOT / folder).rglob("*.py")
                 if "build" not in p.parts)


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(ROOT)) for p in MODULES])
def test_no_name_is_defined_twice_at_module_level(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    names = collections.Counter(node.name for node in tree.body
                                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                     ast.ClassDef)))
    assert [name for name, count in names.items() if count > 1] == []
