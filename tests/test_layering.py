"""The package's layering (docs/architecture.md): each module imports only modules of its own
layer or below, at module level (no import inside a function, but for `ON_FIRST_USE`), never
another module's private name, and the import graph has no cycle; every module imports in a
fresh interpreter, and `import raytrace_jax` loads none of the dependencies only some calls use."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "raytrace_jax"

# Lowest first; a module is in the first layer one of whose prefixes it starts with.
LAYERS = {
    "foundations": (
        "_custom_types", "_math", "_stacking", "_validate", "_colour", "_conventions",
        "_image_files", "_devices", "_xla_flags", "_stored",
    ),
    "scene model": (
        "_camera", "_dispersion", "_lights", "_textures", "_materials", "geometry", "_scene",
        "_showcase",
    ),
    "tracer": (
        "_intersect", "_shading", "_texture_mapping", "_level", "_buffer", "_search", "_replay",
        "_signatures", "_edges", "_options", "_warp", "_programs", "_sizing", "_boundary", "_tracer",
        "_batch",
    ),
    "analysis": ("_parameters", "_dogleg", "_fit", "_gradcheck"),
    "files": ("io",),
    "interface": ("", "cli"),  # "": the package's __init__
}  # fmt: skip

# Modules imported inside the functions that use them, with the dependency they bring: its
# import is no part of `import raytrace_jax` (only a fit steps an optimistix solver).
ON_FIRST_USE = {"_dogleg": "optimistix"}
# Dependencies that `import raytrace_jax` does not load: only fits, image files and meshes use them.
LOADED_ON_FIRST_USE = ("optimistix", "OpenImageIO", "colour", "trimesh")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    for rank, prefixes in enumerate(LAYERS.values()):
        if any(module == p or (p and module.startswith(p + ".")) for p in prefixes):
            return rank
    raise AssertionError(f"{module!r} is in no layer of LAYERS")


def _imports(module: str):
    """(imported module, imported names, at module level) of each relative import."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".") if package else []
            base = base[: len(base) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            names = [a.name for a in node.names]
            submodules = [f"{target}.{n}".lstrip(".") for n in names]
            if node.module is None or target not in MODULES:
                for sub in submodules:
                    if sub in MODULES:
                        yield sub, (), id(node) in top
            else:
                yield target, names, id(node) in top


def test_every_module_is_in_a_layer_and_imports_downwards_at_module_level():
    problems = []
    for module in MODULES:
        for target, names, at_top in _imports(module):
            if not at_top and target not in ON_FIRST_USE:
                problems.append(f"{module} imports {target} inside a function")
            if _layer(target) > _layer(module):
                problems.append(f"{module} ({_layer(module)}) imports {target} ({_layer(target)})")
            private = [n for n in names if n.startswith("_") and f"{target}.{n}" not in MODULES]
            if private:
                problems.append(f"{module} imports private {private} from {target}")
    assert not problems, "\n".join(problems)


def test_the_import_graph_has_no_cycle():
    graph = {m: {t for t, _, _ in _imports(m) if t != m} for m in MODULES}
    done, path = set(), []

    def visit(m):
        assert m not in path, "import cycle: " + " -> ".join([*path[path.index(m) :], m])
        if m in done:
            return
        path.append(m)
        for t in graph[m]:
            visit(t)
        path.pop()
        done.add(m)

    for m in MODULES:
        visit(m)


def test_every_module_imports_in_a_fresh_interpreter():
    """With the graph acyclic (above), the order does not matter: one interpreter imports each
    module by name, lowest first."""
    names = ["raytrace_jax" + (f".{m}" if m else "") for m in sorted(MODULES, key=_layer)]
    code = f"import importlib\nfor name in {names!r}:\n    importlib.import_module(name)\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_package_imports_without_the_dependencies_only_some_calls_use():
    """`import raytrace_jax` (what every render and command pays) loads none of them; an
    image file and a mesh file load theirs."""
    code = (
        "import sys, tempfile, numpy as np, raytrace_jax as rt\n"
        f"names = {LOADED_ON_FIRST_USE!r}\n"
        "print(sorted(n for n in names if n in sys.modules))\n"
        "with tempfile.TemporaryDirectory() as d:\n"
        "    rt.write_image(d + '/a.png', np.zeros((2, 2, 3)))\n"
        "    open(d + '/t.obj', 'w').write('v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n')\n"
        "    rt.load_mesh(d + '/t.obj')\n"
        "print(sorted(n for n in names if n in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    first, after = done.stdout.splitlines()
    assert first == "[]"
    assert after == str(sorted({"OpenImageIO", "colour", "trimesh"}))
