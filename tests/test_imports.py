"""Imports of the packages under src/ (issue 10): none inside a function without a reason in
a comment, dependencies one way down the package order (docs/architecture.md, "Packages"),
no cycle between modules, and no rclpy anywhere in xy_stage_analysis."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
# a package may import its own modules and those of the packages in lower layers; the three
# of layer 2 do not import each other
LAYER = {"stage_interfaces": 0, "stage_contract": 1,
         "xy_stage_sim": 2, "afsmc_controller": 2, "contour_planner": 2,
         "xy_stage_analysis": 3, "xy_stage_drive": 4, "xy_stage_bringup": 5}
NOT_CHECKED_FOR_FUNCTION_IMPORTS = ()
SOURCES = sorted(p for p in SRC.rglob("*.py") if "build" not in p.parts)
PACKAGE_MODULES = [p for p in SOURCES if len(p.relative_to(SRC).parts) > 2]   # not setup.py


def module_name(path: Path) -> str:
    """src/PKG/PKG/a/b.py -> PKG.a.b (an __init__.py names its package)."""
    parts = list(path.relative_to(SRC).with_suffix("").parts[1:])
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULE_OF_NAME = {module_name(p): p for p in PACKAGE_MODULES}


def imported_modules(node: ast.AST) -> list[str]:
    """The modules one import statement loads: ``from a.b import c`` is a.b.c if that is one
    of ours, else a.b."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    assert node.level == 0, f"line {node.lineno}: a relative import"
    names = [f"{node.module}.{alias.name}" for alias in node.names]
    return [name if name in MODULE_OF_NAME else node.module for name in names]


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path``: at the top, under an if, in a function."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return [(node.lineno, name) for node in ast.walk(tree)
            if isinstance(node, (ast.Import, ast.ImportFrom)) for name in imported_modules(node)]


def function_imports_without_reason(text: str) -> list[tuple[int, str]]:
    """(line, statement) of the imports inside a function with no comment on their line or
    on the two lines above (the module's source ``text``)."""
    lines = text.splitlines()
    found = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    context = " ".join(lines[max(0, sub.lineno - 3):sub.lineno])
                    if "#" not in context:
                        found.add((sub.lineno, lines[sub.lineno - 1].strip()))
    return sorted(found)


def test_every_import_inside_a_function_says_why():
    checked = [p for p in SOURCES
               if not str(p.relative_to(SRC)).startswith(NOT_CHECKED_FOR_FUNCTION_IMPORTS)]
    assert len(checked) > 40
    missing = [f"{path.relative_to(SRC)}:{line}: {statement}" for path in checked
               for line, statement in function_imports_without_reason(path.read_text())]
    assert missing == [], "imports inside a function without a reason in a comment:\n" + \
        "\n".join(missing)


def test_the_check_sees_an_import_without_a_reason():
    text = ("import json\n"
            "def f():\n    x = 1\n\n    import os\n"
            "def g():\n    # why\n    import sys\n"
            "def h():\n    def inner():\n        from math import pi  # why\n"
            "    # why, two lines up\n    y = 2\n    import re\n")
    assert function_imports_without_reason(text) == [(5, "import os")]


def test_dependencies_point_one_way():
    wrong = []
    for path in PACKAGE_MODULES:
        package = path.relative_to(SRC).parts[0]
        for line, name in imports_of(path):
            target = name.split(".")[0]
            if target not in LAYER or target == package:
                continue
            if LAYER[target] >= LAYER[package]:
                wrong.append(f"{path.relative_to(SRC)}:{line}: {package} imports {name}")
    assert wrong == [], "imports against the package order:\n" + "\n".join(wrong)


def test_no_module_of_xy_stage_analysis_imports_rclpy():
    analysis = [p for p in PACKAGE_MODULES if p.relative_to(SRC).parts[0] == "xy_stage_analysis"]
    assert len(analysis) > 10
    direct = [f"{p.relative_to(SRC)}:{line}: {name}" for p in analysis
              for line, name in imports_of(p) if name.split(".")[0] == "rclpy"]
    assert direct == []
    # nor through another module: import every one of them in a fresh interpreter
    names = sorted(module_name(p) for p in analysis if p.name != "setup.py")
    code = ("import importlib, sys\n"
            f"for name in {names!r}:\n"
            "    importlib.import_module(name)\n"
            "    assert 'rclpy' not in sys.modules, f'{name} brings in rclpy'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr


def is_type_checking(node: ast.AST) -> bool:
    """``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``): never runs."""
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        isinstance(test, ast.Name) and test.id == "TYPE_CHECKING"
        or isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def runtime_imports(path: Path) -> set[str]:
    """Our modules that ``path`` imports, at the top or inside a function (an import inside
    a function can close a cycle too); not those under ``if TYPE_CHECKING:``, which never run."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    pending = [tree]
    while pending:
        node = pending.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.update(n for n in imported_modules(node) if n in MODULE_OF_NAME)
        elif is_type_checking(node):
            pending.extend(node.orelse)
        else:
            pending.extend(ast.iter_child_nodes(node))
    return found


def test_no_import_cycle_between_modules():
    graph = {name: runtime_imports(path) - {name} for name, path in MODULE_OF_NAME.items()}
    cycles = []
    state = {}                       # name -> "open" while on the path, "done" after

    def visit(name, path):
        state[name] = "open"
        for target in sorted(graph[name]):
            if state.get(target) == "open":
                cycles.append(" -> ".join(path[path.index(target):] + [target]))
            elif target not in state:
                visit(target, path + [target])
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert cycles == [], "import cycles:\n" + "\n".join(cycles)


def test_every_package_has_its_place_in_the_order():
    assert sorted(p.name for p in SRC.iterdir() if p.is_dir()) == sorted(LAYER)
