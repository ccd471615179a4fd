"""The package's structure: no import circle among its modules (lazy imports inside functions
count too), and no module takes another module's private names."""

import ast
from pathlib import Path

import tdcr_lib

ROOT = Path(tdcr_lib.__file__).resolve().parent


def _imports():
    """``{module: [(imported module, [names])]}`` over every relative import in the package."""
    mods = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        pkg = list(parts[:-1])
        found = []
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level > 0:
                base = pkg[: len(pkg) - (node.level - 1)]
                if node.module:
                    found.append((".".join(base + [node.module]), [a.name for a in node.names]))
                else:  # from . import trajectories: submodules, or a name of the package itself
                    for a in node.names:
                        found.append(
                            (".".join(base + [a.name]), [])
                            if (ROOT.joinpath(*base, a.name + ".py").is_file() or ROOT.joinpath(*base, a.name).is_dir())
                            else (".".join(base), [a.name])
                        )
        mods[name] = found
    return mods


def test_no_import_circle():
    mods = _imports()
    graph = {m: {t for t, _ in deps if t in mods and t != m} for m, deps in mods.items()}
    state, cycles = {}, []

    def visit(v, stack):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                cycles.append(stack[stack.index(w) :] + [w])
            elif w not in state:
                visit(w, stack)
        stack.pop()
        state[v] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not cycles, f"import circles: {cycles}"
    assert len(graph) > 30


def test_no_private_names_across_modules():
    offenders = [
        (m, t, n)
        for m, deps in _imports().items()
        for t, names in deps
        for n in names
        if n.startswith("_") and not n.startswith("__") and t != m and not t.split(".")[-1].startswith("_")
    ]  # a private module (_rod_kernel) is its owner's
    assert not offenders, f"modules importing another's private names: {offenders}"


LAYERS = ["rods", "learning", "robots", "control", "experiments"]
# what each layer may import (besides itself and the base modules report and _version);
# learning and robots are siblings: neither needs the other
MAY_IMPORT = {
    "rods": set(),
    "learning": {"rods"},
    "robots": {"rods"},
    "control": {"rods", "learning", "robots", "pretrained"},  # the obstacle policy starts from the lab one
    "experiments": {"rods", "learning", "robots", "control", "pretrained"},
    "pretrained": {"rods", "learning", "control"},
}


def _layer(module: str) -> str:
    """``learning.shape_node`` -> ``learning``; a top-level module is its own layer."""
    return module.split(".")[0]


def test_layers_import_only_from_below():
    bad = []
    for m, deps in _imports().items():
        layer = _layer(m)
        if layer not in MAY_IMPORT:
            continue
        for t, _ in deps:
            other = _layer(t)
            if other in (layer, "report", "_version") or other in MAY_IMPORT[layer]:
                continue
            bad.append(f"{m} -> {t}")
    assert not bad, f"imports against the layering: {bad}"
    assert {_layer(m) for m in _imports()} >= set(LAYERS)  # the test sees every layer's modules


def test_every_layer_is_a_package_and_flat_modules_are_few():
    for layer in LAYERS:
        assert (ROOT / layer / "__init__.py").is_file()
        assert (ROOT / layer / "__init__.py").read_text().startswith('"""')  # says what the layer holds
    flat = sorted(p.name for p in ROOT.glob("*.py"))
    assert flat == ["__init__.py", "__main__.py", "_version.py", "pretrained.py", "report.py"], flat


def test_version_01_module_paths_name_the_same_modules():
    import importlib

    import tdcr_lib.learning.shape_node
    import tdcr_lib.robots.hardware.fake_firmware
    import tdcr_lib.robots.sim

    assert importlib.import_module("tdcr_lib.shape_node") is tdcr_lib.learning.shape_node
    assert importlib.import_module("tdcr_lib.sim") is tdcr_lib.robots.sim
    assert importlib.import_module("tdcr_lib.hardware.fake_firmware") is tdcr_lib.robots.hardware.fake_firmware
    from tdcr_lib.hardware import connect  # the lab's entry point, as the README wrote it before

    assert connect is tdcr_lib.robots.hardware.connect
