r"""The house drawn from the package's imports: each part imports only parts below it (data
flows one way), no two parts import each other, and the package's own modules are imported
at the top of each file (only optional dependencies are imported where they are used)."""
import ast
import os

PACKAGE = os.path.join(os.path.dirname(__file__), "..", "torch_unisoma")
# from the foot of the house up; a part may import from its own floor and the floors below
FLOORS = [
    {"utils", "ops"},
    {"data"},
    {"io", "transforms", "nn"},
    {"models", "datasets"},
    {"compat", "training"},
    {"report", "config"},
    {"experiment", "export", "stability", "smoke"},
    {"demo"},
    {"cli", "__main__", "__init__"},
]
FLOOR = {part: level for level, parts in enumerate(FLOORS) for part in parts}


def own_imports():
    r"""``(part, imported part, line, inside a function)`` for every import of the package's own modules."""
    found = []
    for folder, _, files in os.walk(PACKAGE):
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            module = os.path.relpath(path, PACKAGE)[:-3].replace(os.sep, ".")
            package = module.rsplit(".", 1)[0] if "." in module and not module.endswith("__init__") else (
                module[: -len(".__init__")] if module.endswith(".__init__") else "")
            tree = ast.parse(open(path).read())
            inner = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                     for n in ast.walk(f)}
            for node in ast.walk(tree):
                if not isinstance(node, ast.ImportFrom) or not node.level:
                    continue
                base = package.split(".") if package else []
                base = base[: len(base) - node.level + 1] if node.level > 1 else base
                target = ".".join(base + ([node.module] if node.module else []))
                part = module.split(".")[0]
                other = target.split(".")[0] if target else node.names[0].name
                found.append((part, other, f"{module}:{node.lineno}", id(node) in inner))
    return found


def test_every_part_of_the_package_has_a_floor():
    parts = {name[:-3] if name.endswith(".py") else name for name in os.listdir(PACKAGE)
             if not name.startswith((".", "_")) or name in ("__init__.py", "__main__.py")}
    parts.discard("__pycache__")
    assert parts <= set(FLOOR), f"parts without a floor: {sorted(parts - set(FLOOR))}"


def test_no_part_imports_one_above_it():
    up = [f"{where}: {part} imports {other}" for part, other, where, _ in own_imports()
          if other in FLOOR and FLOOR[other] > FLOOR[part]]
    assert up == []


def test_no_two_parts_import_each_other():
    arrows = {(part, other) for part, other, _, _ in own_imports() if part != other}
    assert sorted((a, b) for a, b in arrows if (b, a) in arrows and a < b) == []


def test_own_modules_are_imported_at_the_top_of_each_file():
    inside = [where for _, _, where, in_function in own_imports() if in_function]
    assert inside == []
