"""The layers of ssrl as its imports draw them: each layer imports only from those below it, no
circle, no private name taken from another module, no import of what is not there, and an
import inside a function only where it says why.

Read from the source (module- and function-level imports alike), so a circle that Python
tolerates at run time, because one side imports inside a function, still shows.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# The repository's top-level folders installed under ssrl (pyproject's package-dir).
MAPPED = {"ssrl.tasks": ROOT / "tasks", "ssrl.models": ROOT / "models"}


def _modules() -> dict[str, Path]:
    mods = {}
    for p in sorted((ROOT / "ssrl").rglob("*.py")):
        name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    for package, folder in MAPPED.items():
        for p in sorted(folder.rglob("*.py")):
            name = ".".join((package, *p.relative_to(folder).with_suffix("").parts))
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
    business: ``ssrl.video.scene`` importing ``ssrl.video.overlay`` is not an edge to
    ``ssrl.video``)."""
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


# The rooms, bottom first: a module imports only from its own layer and those below it.
LAYERS = (
    # The dm_control task other people import: it knows nothing of the rest.
    ("tasks", ("ssrl.tasks", "ssrl.models")),
    ("base", ("ssrl", "ssrl.storage", "ssrl.config")),
    ("learners", ("ssrl.learners",)),
    ("followers", ("ssrl.followers", "ssrl.leader", "ssrl.planner")),
    ("engine", ("ssrl.engine",)),
    ("adapters", ("ssrl.adapters",)),
    ("experiments", ("ssrl.experiments",)),
    ("video", ("ssrl.video", "ssrl.play")),
    ("studies", ("ssrl.studies",)),
    ("tools", ("ssrl.tools",)),
    # The face: the command, its sub-commands, and the entry points that run it.
    ("cli", ("ssrl.cli", "ssrl.commands", "ssrl.__main__", "ssrl.video.__main__")),
)

# Private names (_x) shared across modules, each with the reason it stays.
PRIVATE_ALLOWED = {
    # The learners' argument checks and state helpers live in predictors and
    # serve the other learners and two Followers; the learners are being reworked on another
    # branch, which is to make them public in one place (left to it: a rename here would
    # conflict).
    ("ssrl.learners.qlearning", "ssrl.learners.predictors"),
    ("ssrl.learners.recognizer", "ssrl.learners.predictors"),
    ("ssrl.learners.switching", "ssrl.learners.predictors"),
    ("ssrl.learners.switching", "ssrl.learners.qlearning"),
    ("ssrl.followers.modular", "ssrl.learners.predictors"),
    ("ssrl.followers.mmrl", "ssrl.learners.predictors"),
}

# Modules whose function-level imports of ssrl need no comment each, and why.
LAZY_MODULES = {
    # A sub-command's module is imported when that sub-command runs, so `ssrl --help` and the
    # light commands start without MuJoCo, dm_control or the optional extras.
    "ssrl.cli": "one import per sub-command, when it runs",
    "ssrl.commands": "one import per sub-command, when it runs",
}


def layer_of(module: str) -> int:
    """The index in LAYERS of the longest prefix that holds `module`."""
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > best[1]):
                best = (i, len(p))
    assert best is not None, f"{module} is in no layer of LAYERS"
    return best[0]


def _upward(edges: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{m} ({LAYERS[layer_of(m)][0]}) imports {t} ({LAYERS[layer_of(t)][0]})"
        for m, targets in edges.items()
        for t in targets
        if layer_of(t) > layer_of(m)
    )


def test_the_layer_check_finds_an_upward_import():
    edges = {"ssrl.engine.replay": {"ssrl.experiments.exp1", "ssrl.followers.registry"}}
    assert _upward(edges) == [
        "ssrl.engine.replay (engine) imports ssrl.experiments.exp1 (experiments)"
    ]
    assert layer_of("ssrl.leader") == layer_of("ssrl.followers.base")
    assert layer_of("ssrl") < layer_of("ssrl.learners.predictors")


def test_every_module_imports_only_from_its_layer_and_below():
    upward = _upward(_edges(_modules()))
    assert not upward, "imports against the layer order:\n" + "\n".join(upward)


def _private_imports(mods: dict[str, Path]) -> list[tuple[str, str, str]]:
    """(module, imported module, name) of every private name taken from another module."""
    found = []
    for m, p in mods.items():
        for base, names in _imports(m, p):
            if base.split(".")[0] != "ssrl" or base == m:
                continue
            for n in names:
                if n.startswith("_") and not (n.startswith("__") and n.endswith("__")):
                    found.append((m, base, n))
    return found


def test_no_private_name_is_imported_from_another_module():
    bad = [
        f"{m}: from {base} import {n}"
        for m, base, n in _private_imports(_modules())
        if (m, base) not in PRIVATE_ALLOWED
    ]
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def _function_level_imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import of ssrl inside a function."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for sub in ast.walk(node):
            if isinstance(sub, ast.ImportFrom) and sub.level == 0 and sub.module:
                targets = [sub.module]
            elif isinstance(sub, ast.Import):
                targets = [a.name for a in sub.names]
            else:
                continue
            out += [
                (sub.lineno, t) for t in targets if t.split(".")[0] == "ssrl" and not _is_task(t)
            ]
    return sorted(set(out))


def _is_task(module: str) -> bool:
    """The task (and its models) loads MuJoCo and dm_control: a module that needs it in one
    function only imports it there, so the numpy layers and `ssrl --help` start without them."""
    return any(module == m or module.startswith(m + ".") for m in MAPPED)


def _says_why(lines: list[str], lineno: int) -> bool:
    """A comment on the import's line or on the lines right above it (past the other imports
    of the same block)."""
    if "#" in lines[lineno - 1]:
        return True
    i = lineno - 2
    while i >= 0:
        text = lines[i].strip()
        if text.startswith("#"):
            return True
        if not (text.startswith(("from ", "import ")) or text.endswith((",", "(", ")"))):
            return False
        i -= 1
    return False


def test_the_comment_check_needs_a_comment():
    lines = [
        "def f():",
        "    # GL: loaded at the first frame",
        "    from a import b",
        "    import c",
    ]
    assert _says_why(lines, 3) and _says_why(lines, 4)
    assert not _says_why(["def f():", "    x = 1", "    from a import b"], 3)


def test_every_function_level_import_of_ssrl_says_why():
    """Imports inside functions hide the graph: they stay only for a heavy optional dependency
    (torch, Ray, GL, gymnasium) or a real circle at import time, each saying so."""
    silent = []
    for m, p in _modules().items():
        if m in LAZY_MODULES:
            continue
        lines = p.read_text().splitlines()
        silent += [
            f"{p.relative_to(ROOT)}:{n}: import of {t}"
            for n, t in _function_level_imports(p)
            if not _says_why(lines, n)
        ]
    assert not silent, "function-level imports without a reason:\n" + "\n".join(silent)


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
