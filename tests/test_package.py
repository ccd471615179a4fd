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
