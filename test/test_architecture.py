"""The layers of ehb_hil, enforced on the source: every import statement, at any depth.

Every module of ``ehb_hil/`` is parsed with :mod:`ast`, and every ``import`` and ``from ... import`` in
it is collected, at module level and inside functions, classes, ``if TYPE_CHECKING:`` and ``try:``
blocks alike; relative imports are resolved against the module's package. (Dynamic imports,
``importlib.import_module(name)``, are not seen.) ``from P import x`` is an import of the module
``P.x`` when that is a module, else of ``P``.

The layers, lowest first (:data:`LAYERS`)::

    leaves       ehb_hil.errors, ehb_hil.topics, ehb_hil.cliargs, ehb_hil.layouts (and the package root ehb_hil)
    core         ehb_hil.core
    params       ehb_hil.params
    wire         ehb_hil.wire
    bag          ehb_hil.bag
    nodes        ehb_hil.nodes
    campaign     ehb_hil.campaign
    sweep        ehb_hil.sweep
    front ends   ehb_hil.cli, ehb_hil.bench (and ehb_hil.__main__)

The rules, each a test below:

(a) a module imports only modules of its own layer or of lower layers. Nothing in ehb_hil imports a
    front end (neither does the other front end); only ``ehb_hil.__main__`` may import ``ehb_hil.cli``.
    Every module is in a layer, and so is every ehb_hil module it imports.
(b) no import cycle: the strongly connected components of the graph of module-level *and*
    function-level imports are single modules, within a package too (``bag.figures`` importing
    ``bag.score`` and ``bag.score`` importing ``bag.figures`` in a function is a cycle).
(c) no module under ``ehb_hil/nodes/`` imports a node module (``ehb_hil.nodes.*_node``) other than
    its own: nodes share code through ``ehb_hil.nodes.common`` and the other non-node modules of nodes/.
    (The composition container ``ehb_hil.nodes.rig`` loads the node classes by ``module:Class`` name
    with importlib, as a ROS 2 component container does: it holds nodes, it shares no code with them.)
(d) nothing under core/, params/, wire/, bag/ and sweep/ imports rclpy, rosidl, rmw or a ROS message
    package (``*_msgs``, ``*_srvs``, ``*_interfaces``); core/ not rosbags or mcap either. By source
    (at any depth), and by what importing every module of the package loads. (sweep/ reaches the rig
    only through the campaign runner, imported inside its confirm function.)
(e) each node module, ``ehb_hil/nodes/*_node.py``, is at most 400 lines.

**The compat-shim exemption** (to be dropped once the shims are gone): a *compat shim* is a module
whose text contains ``# compat:`` and whose body, comments and docstring aside, is only imports (and
an ``__all__``, and an ``if __name__ == "__main__":`` block for a moved ``python -m`` entry point):
a re-export left at an old path while modules move. Shims are exempt from (a) and (b): their own
imports are not checked, and an import *of* a shim counts as an import of the modules the shim
re-exports from (so a module importing an old path is checked against where the code now is). They
are still subject to (c), (d) and (e). The failure messages of (a) and (b) name the shims exempted.
"""

from __future__ import annotations

import ast
import functools
import pathlib
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ehb_hil"
CORE = PACKAGE / "core"
ROS_MODULES = ("rclpy", "rosidl", "std_msgs", "sensor_msgs", "trajectory_msgs", "diagnostic_msgs",
               "rosgraph_msgs", "builtin_interfaces", "rosbags", "mcap")

#: (layer, its top-level modules or packages), lowest first. ``ehb_hil`` itself (the package root) is a
#: leaf: importing any module of ehb_hil runs it.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("leaves", ("ehb_hil", "ehb_hil.errors", "ehb_hil.topics", "ehb_hil.cliargs", "ehb_hil.layouts")),
    ("core", ("ehb_hil.core",)),
    ("params", ("ehb_hil.params",)),
    ("wire", ("ehb_hil.wire",)),
    ("bag", ("ehb_hil.bag",)),
    ("nodes", ("ehb_hil.nodes",)),
    ("campaign", ("ehb_hil.campaign",)),
    ("sweep", ("ehb_hil.sweep",)),
    ("front ends", ("ehb_hil.cli", "ehb_hil.bench", "ehb_hil.__main__")),
)
FRONT_ENDS = "front ends"
#: Rule (d): the packages that import no ROS, and what else each must not import.
ROS_FREE = {"ehb_hil.core": ("rosbags", "mcap", "mcap_ros2"), "ehb_hil.params": (), "ehb_hil.wire": (),
            "ehb_hil.bag": (), "ehb_hil.sweep": ()}
NODE_MODULE_MAX_LINES = 400  # rule (e)
COMPAT_MARK = "# compat:"


# --------------------------------------------------------------------------- the modules and their imports
@dataclass(frozen=True)
class Module:
    name: str
    path: pathlib.Path
    text: str
    tree: ast.Module

    @property
    def is_package(self) -> bool:
        return self.path.name == "__init__.py"

    @property
    def rel(self) -> str:
        return str(self.path.relative_to(ROOT))


@dataclass(frozen=True)
class Import:
    """One imported module of one import statement."""

    importer: str
    target: str  # absolute dotted name: an ehb_hil module (resolved as above) or an external module
    line: int
    statement: str
    in_function: bool

    def where(self, known: dict[str, Module]) -> str:
        """``importer (path:line): `statement` `` for a failure message."""
        scope = " (inside a function)" if self.in_function else ""
        return f"{self.importer} ({known[self.importer].rel}:{self.line}): `{self.statement}`{scope}"


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.lru_cache(maxsize=None)
def modules() -> dict[str, Module]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        text = path.read_text()
        out[_module_name(path)] = Module(_module_name(path), path, text, ast.parse(text, filename=str(path)))
    return out


def _internal(name: str) -> bool:
    return name == "ehb_hil" or name.startswith("ehb_hil.")


def _resolve(name: str, known: dict[str, Module]) -> str:
    """An ehb_hil name as the module it denotes: itself if a module, else its longest module prefix
    (``ehb_hil.bag.BagError`` -> ``ehb_hil.bag``); unchanged if no prefix below the root is a module (a
    missing module, or a namespace package such as a directory without ``__init__.py``)."""
    parts = name.split(".")
    if len(parts) == 1:
        return name
    for n in range(len(parts), 1, -1):
        candidate = ".".join(parts[:n])
        if candidate in known:
            return candidate
    return name


class _Collector(ast.NodeVisitor):
    def __init__(self, module: Module, known: dict[str, Module]) -> None:
        self.module, self.known = module, known
        self.imports: list[Import] = []
        self._depth = 0

    def _scope(self, node: ast.AST) -> None:
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _scope

    def _add(self, node: ast.stmt, target: str) -> None:
        text = " ".join((ast.get_source_segment(self.module.text, node) or ast.unparse(node)).split())
        imp = Import(self.module.name, target, node.lineno, text, self._depth > 0)
        if imp not in self.imports:  # ``from P import a, b`` of two names of one module: one import
            self.imports.append(imp)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(node, _resolve(alias.name, self.known) if _internal(alias.name) else alias.name)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            package = self.module.name.split(".")
            if not self.module.is_package:
                package.pop()
            base_parts = package[:len(package) - (node.level - 1)]
            base = ".".join(base_parts + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        if not _internal(base):
            self._add(node, base)
            return
        for alias in node.names:
            full = f"{base}.{alias.name}"
            self._add(node, full if full in self.known else _resolve(base, self.known))


@functools.lru_cache(maxsize=None)
def imports() -> tuple[Import, ...]:
    known = modules()
    out: list[Import] = []
    for module in known.values():
        collector = _Collector(module, known)
        collector.visit(module.tree)
        out += collector.imports
    return tuple(out)


def imports_of(name: str) -> list[Import]:
    return [i for i in imports() if i.importer == name]


# --------------------------------------------------------------------------- compat shims
def _is_main_guard(node: ast.stmt) -> bool:
    """``if __name__ == "__main__":`` (a moved ``python -m`` entry point, run only as a script)."""
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name) and test.left.id == "__name__"
            and len(test.comparators) == 1 and isinstance(test.comparators[0], ast.Constant)
            and test.comparators[0].value == "__main__" and not node.orelse)


def _is_reexport_statement(node: ast.stmt) -> bool:
    if isinstance(node, (ast.Import, ast.ImportFrom)) or _is_main_guard(node):
        return True
    if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
        return True  # the docstring
    targets = (node.targets if isinstance(node, ast.Assign) else [node.target]
               if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else [])
    return bool(targets) and all(isinstance(t, ast.Name) and t.id == "__all__" for t in targets)


@functools.lru_cache(maxsize=None)
def compat_shims() -> tuple[str, ...]:
    """The modules exempt from rules (a) and (b): ``# compat:`` in the text, only re-imports in the body."""
    return tuple(name for name, m in modules().items()
                 if COMPAT_MARK in m.text and m.tree.body and all(map(_is_reexport_statement, m.tree.body)))


def _shim_note() -> str:
    shims = compat_shims()
    return f"\n(compat shims exempted from (a) and (b): {', '.join(shims)})" if shims else ""


def effective_targets(target: str, seen: frozenset[str] = frozenset()) -> set[str]:
    """``target``, or for a compat shim the (non-shim) ehb_hil modules it re-exports from."""
    if target not in compat_shims():
        return {target}
    out: set[str] = set()
    for imp in imports_of(target):
        if _internal(imp.target) and imp.target not in seen and imp.target != target:
            out |= effective_targets(imp.target, seen | {target})
    return out


# --------------------------------------------------------------------------- layers
def _component(name: str) -> tuple[int, str] | None:
    """(layer index, the layer's top-level module) of an ehb_hil module, None if in no layer."""
    for index, (_, tops) in enumerate(LAYERS):
        for top in tops:
            if name == top or (top != "ehb_hil" and name.startswith(top + ".")):
                return index, top
    return None


def _layer_name(index: int) -> str:
    return LAYERS[index][0]


def rule_a_violations() -> list[str]:
    out = []
    shims = set(compat_shims())
    known = modules()
    for name, module in known.items():
        if name not in shims and _component(name) is None:
            out.append(f"{name} ({module.rel}): rule (a): the module is in no layer")
    for imp in imports():
        if imp.importer in shims or not _internal(imp.target):
            continue
        own = _component(imp.importer)
        if own is None:
            continue  # reported above, once per module
        for target in sorted(effective_targets(imp.target)):
            via = "" if target == imp.target else f" (via compat shim {imp.target})"
            theirs = _component(target)
            if theirs is None:
                out.append(f"{imp.where(known)}: rule (a): imports {target}{via}, which is in no layer")
            elif _layer_name(theirs[0]) == FRONT_ENDS and theirs[1] != own[1]:
                if not (imp.importer == "ehb_hil.__main__" and theirs[1] == "ehb_hil.cli"):
                    out.append(f"{imp.where(known)}: rule (a): imports the front end {target}{via}; nothing in "
                               f"ehb_hil imports a front end (only ehb_hil.__main__ may import ehb_hil.cli)")
            elif theirs[0] > own[0]:
                out.append(f"{imp.where(known)}: rule (a): layer {_layer_name(own[0])} imports {target}{via} of "
                           f"the higher layer {_layer_name(theirs[0])}")
    return out


def test_rule_a_every_import_runs_to_the_same_or_a_lower_layer() -> None:
    """Rule (a); compat shims exempt (see the module docstring)."""
    violations = rule_a_violations()
    assert not violations, (f"{len(violations)} violation(s) of rule (a) (layers, lowest first: "
                            + " -> ".join(name for name, _ in LAYERS) + "):\n" + "\n".join(violations)
                            + _shim_note())


# --------------------------------------------------------------------------- cycles
def import_graph() -> dict[str, dict[str, list[Import]]]:
    """importer -> imported module -> the imports behind the edge; compat shims resolved through, left out."""
    shims = set(compat_shims())
    graph: dict[str, dict[str, list[Import]]] = {name: {} for name in modules() if name not in shims}
    for imp in imports():
        if imp.importer in shims or not _internal(imp.target):
            continue
        for target in effective_targets(imp.target):
            if target in graph and target != imp.importer:
                graph[imp.importer].setdefault(target, []).append(imp)
    return graph


def strongly_connected_components(graph: dict[str, dict[str, list[Import]]]) -> list[list[str]]:
    """Tarjan's algorithm, iteratively; each component sorted, the components in discovery order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for succ in successors:
                if succ not in index:
                    index[succ] = low[succ] = counter
                    counter += 1
                    stack.append(succ)
                    on_stack.add(succ)
                    work.append((succ, iter(sorted(graph[succ]))))
                    break
                if succ in on_stack:
                    low[node] = min(low[node], index[succ])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def rule_b_violations() -> list[str]:
    graph = import_graph()
    known = modules()
    out = []
    for component in strongly_connected_components(graph):
        if len(component) < 2:
            continue
        members = set(component)
        edges = [f"    {imp.where(known)} -> {target}" for source in component
                 for target, imps in sorted(graph[source].items()) if target in members for imp in imps]
        out.append(f"rule (b): import cycle among {', '.join(component)}:\n" + "\n".join(edges))
    return out


def test_rule_b_no_import_cycle_even_through_function_level_imports() -> None:
    """Rule (b); compat shims exempt (see the module docstring)."""
    violations = rule_b_violations()
    assert not violations, f"{len(violations)} import cycle(s):\n" + "\n".join(violations) + _shim_note()


def test_cycle_detection_finds_a_cycle_within_a_package() -> None:
    """The SCC check itself: a two-module cycle and a three-module one, and none in a chain."""
    def graph(edges: dict[str, list[str]]) -> dict[str, dict[str, list[Import]]]:
        return {a: {b: [] for b in bs} for a, bs in edges.items()}

    found = strongly_connected_components(graph({"figures": ["score", "reader"], "score": ["figures", "reader"],
                                                 "reader": [], "x": ["y"], "y": ["z"], "z": ["x"]}))
    assert sorted(c for c in found if len(c) > 1) == [["figures", "score"], ["x", "y", "z"]]
    assert all(len(c) == 1 for c in strongly_connected_components(graph({"a": ["b"], "b": ["c"], "c": []})))


# --------------------------------------------------------------------------- nodes
_NODE_MODULE = re.compile(r"^ehb_hil\.nodes\.[A-Za-z0-9_]+_node(?=\.|$)")


def _node_module(name: str) -> str | None:
    match = _NODE_MODULE.match(name)
    return match.group(0) if match else None


def test_rule_c_no_node_module_imports_another_node_module() -> None:
    """Rule (c): a module under nodes/ imports no ``ehb_hil.nodes.*_node`` but its own."""
    known = modules()
    violations = [f"{imp.where(known)}: rule (c): imports the node module {_node_module(imp.target)}; nodes share "
                  f"code through ehb_hil.nodes.common (or another non-node module of nodes/)"
                  for imp in imports()
                  if (imp.importer == "ehb_hil.nodes" or imp.importer.startswith("ehb_hil.nodes."))
                  and _node_module(imp.target) is not None
                  and _node_module(imp.target) != _node_module(imp.importer)]
    assert not violations, f"{len(violations)} violation(s) of rule (c):\n" + "\n".join(violations)


def test_rule_e_node_modules_are_at_most_400_lines() -> None:
    """Rule (e): ``ehb_hil/nodes/*_node.py``, at most 400 lines each."""
    nodes = sorted((PACKAGE / "nodes").rglob("*_node.py"))
    assert nodes, "no node module found under ehb_hil/nodes/"
    long = [f"{m.relative_to(ROOT)}: {n} lines > {NODE_MODULE_MAX_LINES}: rule (e)"
            for m in nodes if (n := len(m.read_text().splitlines())) > NODE_MODULE_MAX_LINES]
    assert not long, f"{len(long)} node module(s) too long:\n" + "\n".join(long)


# --------------------------------------------------------------------------- ROS stays out of the lower layers
def is_ros(name: str, extra: tuple[str, ...] = ()) -> bool:
    """Whether the (external) module ``name`` is rclpy, rosidl, rmw, rcl or a ROS message/interface package."""
    top = name.split(".")[0]
    return (top in extra or top.startswith(("rclpy", "rcl_", "rosidl", "rmw"))
            or top.endswith(("_msgs", "_srvs", "_interfaces")))


@pytest.mark.parametrize("package", list(ROS_FREE))
def test_rule_d_no_lower_layer_module_imports_ros_by_source(package: str) -> None:
    """Rule (d), by source at any depth: core/, params/, wire/, bag/, sweep/ (core/ not rosbags or mcap either)."""
    known = modules()
    extra = ROS_FREE[package]
    violations = [f"{imp.where(known)}: rule (d): {package} imports the ROS module {imp.target}"
                  for imp in imports()
                  if (imp.importer == package or imp.importer.startswith(package + "."))
                  and not _internal(imp.target) and is_ros(imp.target, extra)]
    assert not violations, f"{len(violations)} violation(s) of rule (d):\n" + "\n".join(violations)


def test_no_core_module_imports_ros_by_source():
    offenders = []
    for path in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in ROS_MODULES]
    assert not offenders, offenders


def test_importing_the_whole_core_loads_no_ros_module():
    modules = sorted("ehb_hil.core." + ".".join(p.relative_to(CORE).with_suffix("").parts)
                     for p in CORE.rglob("*.py") if p.name != "__init__.py")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + f"print(sorted(m for m in sys.modules if m.split('.')[0] in {ROS_MODULES!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert len(modules) >= 12


@pytest.mark.parametrize("package", ["ehb_hil.params", "ehb_hil.wire", "ehb_hil.bag", "ehb_hil.sweep"])
def test_importing_a_lower_layer_loads_no_ros_module(package: str) -> None:
    """Rule (d), by what is loaded: importing every module of params/, wire/, bag/, sweep/ loads no rclpy,
    rosidl, rmw or message package (what they import at module level, directly or not)."""
    names = sorted(name for name in modules() if name == package or name.startswith(package + "."))
    if not names:
        pytest.skip(f"no {package} yet")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in names)
            + "print('\\n'.join(sorted(m for m in sys.modules if m.split('.')[0].startswith(('rclpy', 'rcl_', "
              "'rosidl', 'rmw')) or m.split('.')[0].endswith(('_msgs', '_srvs', '_interfaces')))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, f"importing {package}'s modules failed:\n{out.stderr}"
    loaded = out.stdout.split()
    assert not loaded, f"rule (d): importing {', '.join(names)} loads ROS modules: {loaded}"


def test_campaign_planning_and_reporting_load_no_rclpy():
    """Scenarios, claims and the report are plain Python: a campaign is validated before any ROS import."""
    code = ("import sys\nimport ehb_hil.campaign.scenario, ehb_hil.campaign.claims, ehb_hil.campaign.summary\n"
            "import ehb_hil.campaign.runner\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl', 'diagnostic_msgs')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- the checker itself
def test_imports_inside_functions_and_relative_imports_are_collected() -> None:
    """The collector sees a function-level import, resolves ``from . import`` and ``from .. import``, and
    keeps the name of a module that does not exist."""
    known = {name: None for name in ("ehb_hil", "ehb_hil.bag", "ehb_hil.bag.score", "ehb_hil.bag.figures",
                                     "ehb_hil.core", "ehb_hil.core.metrics")}
    text = ("from . import score\nfrom .score import run\nfrom ..core.metrics import m\nfrom ehb_hil.bag import X\n"
            "def f():\n    import rclpy\n    from ehb_hil.bag.figures import g\nimport ehb_hil.nowhere.x\n"
            "from ehb_hil import __version__\n")
    module = Module("ehb_hil.bag.figures", PACKAGE / "bag" / "figures.py", text, ast.parse(text))
    collector = _Collector(module, known)  # type: ignore[arg-type]
    collector.visit(module.tree)
    got = [(i.target, i.line, i.in_function) for i in collector.imports]
    assert got == [("ehb_hil.bag.score", 1, False), ("ehb_hil.bag.score", 2, False),
                   ("ehb_hil.core.metrics", 3, False), ("ehb_hil.bag", 4, False), ("rclpy", 6, True),
                   ("ehb_hil.bag.figures", 7, True), ("ehb_hil.nowhere.x", 8, False), ("ehb_hil", 9, False)]
    assert len(modules()) >= 40 and any(i.in_function for i in imports())
