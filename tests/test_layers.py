"""The package's dependency order (docs/development.md, "Layers"): each part imports only the
parts listed before it, at module level or inside a function."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).parents[1] / "swiftdiff"
DOCS = Path(__file__).parents[1] / "docs" / "development.md"


def layer_order(block: int = 0) -> list[str]:
    """The parts of the `block`-th order under "## Layers": 0 the package's, 1 the modules of study/."""
    return DOCS.read_text().split("## Layers", 1)[1].split("```text")[block + 1].split("```", 1)[0].split()


def part_of(path: Path) -> str:
    """The top-level module or subpackage a file belongs to."""
    return path.relative_to(PACKAGE).with_suffix("").parts[0]


def imported_parts(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        modules = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        elif isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        for module in modules:
            words = module.split(".")
            if words[0] == "swiftdiff" and len(words) > 1:
                found.add(words[1])
    return found


def test_every_part_is_in_the_order_once():
    order = layer_order()
    parts = {part_of(path) for path in PACKAGE.rglob("*.py")} - {"__init__"}
    parts |= {path.name for path in PACKAGE.iterdir() if path.is_dir() and (path / "__init__.py").exists()}
    assert len(order) == len(set(order)) and set(order) == parts, set(order) ^ parts


def test_no_part_imports_a_part_after_it():
    rank = {part: index for index, part in enumerate(layer_order())}
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == PACKAGE / "__init__.py":
            continue
        part = part_of(path)
        for imported in imported_parts(path) - {part, "__version__"}:
            if imported in rank and rank[imported] > rank[part]:
                upward.append(f"{path.relative_to(PACKAGE.parent)} imports {imported}")
    assert not upward, upward


def test_the_modules_of_the_study_package_keep_their_order():
    order = layer_order(1)
    study = PACKAGE / "study"
    modules = {path.stem for path in study.glob("*.py")} - {"__init__"}
    assert len(order) == len(set(order)) and set(order) == modules, set(order) ^ modules
    rank = {module: index for index, module in enumerate(order)}
    upward = []
    for path in sorted(study.glob("*.py")):
        if path.stem == "__init__":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("swiftdiff.study."):
                imported = node.module.split(".")[2]
                if rank[imported] > rank[path.stem]:
                    upward.append(f"{path.name} imports {imported}")
    assert not upward, upward
