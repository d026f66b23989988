"""The layers of ssrl as its imports draw them: no circle, and no import of what is not there.

Read from the source (module- and function-level imports alike), so a circle that Python
tolerates at run time, because one side imports inside a function, still shows.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    mods = {}
    for p in sorted((ROOT / "ssrl").rglob("*.py")):
        name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    assert {"ssrl", "ssrl.cli", "ssrl.experiments.exp1"} <= set(mods), f"no ssrl under {ROOT}"
    return mods


def _imports(name: str, path: Path) -> list[tuple[str, list[str]]]:
    """(imported module, names taken from it) of every import statement in the file."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.append((base, [a.name for a in node.names]))
    return out


def _edges(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the ssrl modules it imports (a package's own submodules are not its parents'
    business: ``ssrl.video.scene`` importing ``ssrl.video.gl`` is not an edge to ``ssrl.video``)."""
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for base, names in _imports(m, p):
            for target in [base, *(f"{base}.{n}" for n in names)]:
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target != m and not m.startswith(target + "."):
                    edges[m].add(target)
    return edges


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in edges:
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                elif child in on_stack:
                    low[v] = min(low[v], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_the_cycle_finder_finds_a_circle():
    """The check itself can fail: a two-module and a three-module circle are both reported."""
    edges = {"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c", "a"}, "f": {"a"}}
    assert sorted(_circles(edges)) == [["a", "b"], ["c", "d", "e"]]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_among_ssrl_modules():
    circles = _circles(_edges(_modules()))
    assert not circles, "import circle(s): " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_experiment_layer_never_imports_the_bench():
    """`ssrl bench` sits above the experiments; timing helpers live in `ssrl.engine.timing`."""
    edges = _edges(_modules())
    upward = sorted(
        m
        for m, ts in edges.items()
        if m.startswith("ssrl.experiments")
        and any(t == "ssrl.tools.bench" or t.startswith("ssrl.video") for t in ts)
    )
    assert not upward, f"{upward} import ssrl.tools.bench or ssrl.video"
    assert edges["ssrl.engine.timing"] == set(), (
        "ssrl.engine.timing is the bottom layer: it imports no ssrl"
    )


def test_every_ssrl_import_names_a_module_that_exists():
    """A removed or renamed module is an error here, not only in the code path that imports it
    inside a function (a Ray worker, a benchmark row)."""
    mods = _modules()
    missing = []
    for m, p in mods.items():
        for base, names in _imports(m, p):
            if base.split(".")[0] != "ssrl":
                continue
            if base not in mods:
                missing.append(f"{m}: {base}")
            elif mods[base].name == "__init__.py":
                # from a package, each name is a submodule or something its __init__ defines
                init = mods[base].read_text()
                missing.extend(
                    f"{m}: {base}.{n}"
                    for n in names
                    if f"{base}.{n}" not in mods and n != "*" and n not in init
                )
    assert not missing, f"imports of modules that do not exist: {missing}"
