"""The layout of ``harness/`` and ``harness_cli/``: no import circle (there, in
``reports/`` and across them), layers that import only downwards (:data:`LAYERS`, lazy
imports counted), short modules (or a reason; there, in ``envs/`` and ``reports/``), light
package files."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("harness", "harness_cli")
CIRCLE_FREE = (*PACKAGES, "reports")  # no import circle within or across these
LONG = 300
REASON = "Longer than 300 lines because"
SHORT = (*PACKAGES, "envs", "reports")  # every module here is short or says why
# Long modules whose reason is written here rather than in their docstring, each with it.
LONG_FOR_NOW: dict[str, str] = {
    # reports/ came under the rule with issue 39.5; these are not split yet.
    "reports.build": "not split yet: the report's assembly (306 lines)",
    "reports.fetch": "not split yet: MLflow reads of runs, evals, finals (324 lines)",
    "reports.paper_claims": "not split yet: the four claims' checks (307 lines)",
    "reports.pdf": "not split yet: the PDF's pages and layout (375 lines)",
    "reports.tables": "not split yet: Tables 4-5 and the greedy tables (447 lines)",
}
# The layers, lowest first: a module imports from its own layer or a lower one, never a
# higher one (an import inside a function counts). A name stands for its module and every
# module under it; every module of LAYERED belongs to one layer (the package roots, which
# import nothing, excepted). Read from the code: the UR5 env knows nothing of the harness;
# the contract (tag names, paths) is under everything; ownership (claims, store locks) and
# the env registry (a gymnasium id's lookup and probe) need only the contract; the
# config's validation probes an env through the registry; the store records configs; the
# health rules judge a run's numbers; training records into the store and ends runs by
# the rules; a grid trains populations and claims what it trains; the reports read the
# store (and the grids' expansion); the command line is above them all.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("envs",),
    ("harness.contract",),
    ("harness.strict_yaml", "harness.interrupts", "harness.ownership", "harness.env_registry",
     "harness.durations"),
    ("harness.config",),
    ("harness.store",),
    ("harness.health",),
    ("harness.training",),
    ("harness.grids",),
    ("reports",),
    ("harness_cli",),
)
LAYERED = ("envs", *CIRCLE_FREE)
# Subpackages whose __init__ must import nothing (a refusal stays fast).
EMPTY_INITS = ("harness", "harness.training", "harness.grids", "harness.store",
               "harness.health", "harness_cli")


def _modules(root: Path = REPO, packages: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` under ``packages``."""
    out: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imported(name: str, path: Path) -> set[str]:
    """Every name ``path`` imports, at any depth (a lazy import in a function counts, and
    so does ``importlib.import_module`` of a literal name)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, level - 1 parents up
                parts = package.split(".")
                parts = parts[:len(parts) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)
    return out


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the modules of ``modules`` it imports (a name resolved to its longest
    module prefix; importing a module's own package is no edge)."""
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        for target in _imported(name, path):
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name and not name.startswith(target + "."):
                deps.add(target)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def layer_of(name: str, layers: tuple[tuple[str, ...], ...] = LAYERS) -> int | None:
    """The index of the layer ``name`` is in (its longest declared prefix), None if none."""
    best: tuple[int, int] | None = None  # (length of the prefix, layer)
    for level, members in enumerate(layers):
        for member in members:
            if (name == member or name.startswith(member + ".")) and (
                    best is None or len(member) > best[0]):
                best = (len(member), level)
    return None if best is None else best[1]


def layer_problems(modules: dict[str, Path],
                   layers: tuple[tuple[str, ...], ...] = LAYERS) -> list[str]:
    """Each import of ``modules`` from a lower layer to a higher one, and each module no
    layer holds (a package root that imports nothing excepted), as a line."""
    graph = import_graph(modules)
    out: list[str] = []
    for name in sorted(graph):
        level = layer_of(name, layers)
        if level is None:
            if graph[name] or modules[name].name != "__init__.py":
                out.append(f"{name} is in no layer (add it to LAYERS)")
            continue
        for target in sorted(graph[name]):
            up = layer_of(target, layers)
            if up is not None and up > level:
                out.append(f"{name} (layer {level}) imports {target} (layer {up}): upwards")
    return out


def check_layers(modules: dict[str, Path],
                 layers: tuple[tuple[str, ...], ...] = LAYERS) -> None:
    """Raise ``AssertionError`` naming every :func:`layer_problems` line."""
    problems = layer_problems(modules, layers)
    assert not problems, "imports against the layers:\n" + "\n".join(problems)


def test_the_cycle_finder_finds_a_circle_through_a_lazy_import(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import x\n")
    (pkg / "b.py").write_text("def x():\n    from pkg import a\n")
    (pkg / "c.py").write_text("from . import a\n")
    graph = import_graph(_modules(tmp_path, ("pkg",)))
    assert graph["pkg.c"] == {"pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.b"]]


def test_the_layer_rule_reports_an_upward_lazy_import(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "low").mkdir(parents=True)
    for path in (pkg / "__init__.py", pkg / "low" / "__init__.py"):
        path.write_text("")
    (pkg / "base.py").write_text("X = 1\n")
    (pkg / "low" / "a.py").write_text("from pkg.base import X\n\n\ndef f():\n"
                                      "    from pkg.high import y\n")
    (pkg / "low" / "b.py").write_text("import importlib\n\n\ndef g():\n"
                                      "    return importlib.import_module('pkg.high')\n")
    (pkg / "high.py").write_text("from pkg.low.a import f\ny = f\n")
    layers = (("pkg.base",), ("pkg.low",), ("pkg.high",))
    modules = _modules(tmp_path, ("pkg",))
    assert layer_problems(modules, layers) == [
        "pkg.low.a (layer 1) imports pkg.high (layer 2): upwards",
        "pkg.low.b (layer 1) imports pkg.high (layer 2): upwards"]
    with pytest.raises(AssertionError, match=r"pkg\.low\.a \(layer 1\) imports pkg\.high"):
        check_layers(modules, layers)
    (pkg / "low" / "a.py").write_text("from pkg.base import X\n")
    (pkg / "low" / "b.py").write_text("")
    check_layers(_modules(tmp_path, ("pkg",)), layers)  # downwards only: nothing to say
    (pkg / "stray.py").write_text("")
    with pytest.raises(AssertionError, match=r"pkg\.stray is in no layer"):
        check_layers(_modules(tmp_path, ("pkg",)), layers)


def test_layers_import_only_downwards() -> None:
    check_layers(_modules(packages=LAYERED))


def test_no_import_circle_in_harness_its_cli_or_reports() -> None:
    assert cycles(import_graph(_modules(packages=CIRCLE_FREE))) == []


def test_no_harness_module_imports_reports() -> None:
    offenders = {name: sorted(t for t in _imported(name, path)
                              if t == "reports" or t.startswith("reports."))
                 for name, path in _modules(packages=("harness",)).items()}
    assert {k: v for k, v in offenders.items() if v} == {}


# The optional peers extra (stable-baselines3, sb3-contrib): imported by the peers alone
# (and benchmarks/), so the core runs without it.
OPTIONAL = ("stable_baselines3", "sb3_contrib")
PEER_MODULES = ("harness.training.peers",)


def test_only_the_peers_import_the_optional_peer_libraries() -> None:
    offenders = {name: sorted(t for t in _imported(name, path)
                              if t.split(".")[0] in OPTIONAL)
                 for name, path in _modules(packages=LAYERED).items()
                 if name not in PEER_MODULES}
    assert {k: v for k, v in offenders.items() if v} == {}
    assert {"stable_baselines3", "sb3_contrib"} <= _imported(
        PEER_MODULES[0], _modules()[PEER_MODULES[0]])  # the rule sees the lazy imports


def long_problem(name: str, path: Path, allowed: dict[str, str] = LONG_FOR_NOW,
                 root: Path = REPO) -> str | None:
    """Why ``path`` breaks the 300-line rule, or None: it is short, its docstring says
    :data:`REASON` …, or ``allowed`` gives it a written reason."""
    text = path.read_text(encoding="utf-8")
    n = len(text.splitlines())
    docstring = ast.get_docstring(ast.parse(text)) or ""
    if n <= LONG or REASON in " ".join(docstring.split()) or allowed.get(name, "").strip():
        return None
    return f"{path.relative_to(root)}: {n} lines and no '{REASON} …' in its docstring"


def test_the_length_rule_takes_a_docstring_reason_or_a_listed_one(tmp_path: Path) -> None:
    long = "\n".join(["x = 1"] * (LONG + 1)) + "\n"
    (tmp_path / "a.py").write_text(long)
    (tmp_path / "b.py").write_text(f'"""{REASON} it is a table."""\n' + long)
    (tmp_path / "c.py").write_text("x = 1\n")
    said = {m: long_problem(m, tmp_path / f"{m}.py", {}, tmp_path) for m in ("a", "b", "c")}
    assert said == {"a": f"a.py: {LONG + 1} lines and no '{REASON} …' in its docstring",
                    "b": None, "c": None}
    assert long_problem("a", tmp_path / "a.py", {"a": "being split"}, tmp_path) is None
    assert long_problem("a", tmp_path / "a.py", {"a": " "}, tmp_path) is not None


@pytest.mark.parametrize("name", sorted(_modules(packages=SHORT)))
def test_every_module_is_short_or_says_why(name: str) -> None:
    problem = long_problem(name, _modules(packages=SHORT)[name])
    assert problem is None, problem


@pytest.mark.parametrize("name", EMPTY_INITS)
def test_package_files_import_nothing(name: str) -> None:
    path = _modules()[name]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imports = [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]
    assert not imports, f"{path.relative_to(REPO)} imports at line {imports[0].lineno}"


def test_every_long_for_now_entry_is_still_long() -> None:
    """An entry of LONG_FOR_NOW whose module has come under 300 lines is stale."""
    stale = [name for name in LONG_FOR_NOW
             if len((REPO / (name.replace(".", "/") + ".py")).read_text().splitlines()) <= 300]
    assert not stale, f"LONG_FOR_NOW entries now short (remove them): {stale}"
