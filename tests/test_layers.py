"""The package's structure, checked from its source: no module imports from a layer above its own (lazy imports
inside functions included), and the application layer keeps its functions short (or says why not)."""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "mjx_visuomotor"

# Bottom to top; a module may import its own layer and those below. README's module table states the same.
LAYERS = [
    ("bottom", ["_xla", "geometry", "cameras", "seeding", "interrupt", "processes", "configs", "progress", "sysinfo",
                "data"]),
    ("sim", ["sim"]),
    ("render", ["render"]),
    ("observation", ["observation", "rollout"]),
    ("collection", ["collect", "figures", "reference"]),
    ("learn", ["learn"]),
    ("app", ["app"]),
    ("presets", ["presets"]),
    ("commands", ["commands"]),
    ("cli", ["cli"]),
]
LEVEL = {name: i for i, (_, names) in enumerate(LAYERS) for name in names}


def _module(path: pathlib.Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: pathlib.Path) -> set[str]:
    """The top-level package names (within mjx_visuomotor) a module imports, anywhere in its body."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] if node.module != "mjx_visuomotor" else [f"mjx_visuomotor.{a.name}" for a in node.names]
        out |= {n.split(".")[1] for n in names if n.startswith("mjx_visuomotor.")}
    return out


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_module_has_a_layer():
    top = {_module(p).split(".")[0] for p in MODULES}
    assert top <= set(LEVEL), f"modules with no layer: {sorted(top - set(LEVEL))}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module(p))
def test_no_module_imports_a_layer_above_its_own(path):
    own = LEVEL[_module(path).split(".")[0]]
    above = sorted(name for name in _imports(path) if LEVEL[name] > own)
    assert not above, f"{_module(path)} (layer {LAYERS[own][0]}) imports {above} from above"


def test_the_checker_sees_lazy_imports(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from mjx_visuomotor.app import runs\n    import mjx_visuomotor.cli\n")
    assert _imports(source) == {"app", "cli"}


APP = sorted([*(PACKAGE / "app").rglob("*.py"), *(PACKAGE / "commands").rglob("*.py"), PACKAGE / "cli.py"])


@pytest.mark.parametrize("path", APP, ids=lambda p: _module(p))
def test_application_functions_are_short_or_say_why(path):
    """The application layer's functions stay under ~60 lines; a longer one says why in its docstring ("Long:")."""
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines)" for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.FunctionDef) and node.end_lineno - node.lineno + 1 > 60
            and "Long:" not in (ast.get_docstring(node) or "")]
    assert not long, f"{_module(path)}: {long}"
