"""The package's shape: no import circles, no import from a lower layer into a higher one,
rclpy only under ros/, and files small enough to read (the rules of docs/ARCHITECTURE.md)."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sginit_ros"
# lower layers never import higher ones (function-level imports count too)
LAYERS = [
    ("sginit_ros", "sginit_ros.config", "sginit_ros.modes", "sginit_ros.cpu_info", "sginit_ros.allocator",
     "sginit_ros.openmp"),
    ("sginit_ros.geometry",),
    ("sginit_ros.data",),
    ("sginit_ros.eval", "sginit_ros.priors"),
    ("sginit_ros.training",),
    ("sginit_ros.frontend", "sginit_ros.backend"),
    ("sginit_ros.engine", "sginit_ros.pipeline", "sginit_ros.results", "sginit_ros.demo", "sginit_ros.ablation",
     "sginit_ros.viewer"),
    ("sginit_ros.cli", "sginit_ros.ros"),
]
ROS_ONLY = ("rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_msgs", "std_srvs", "diagnostic_msgs",
            "rosgraph_msgs", "builtin_interfaces", "tf2_msgs", "visualization_msgs")
MAX_LINES, MAX_FACADE_LINES = 400, 350


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(path: Path, modules: dict) -> set[str]:
    """The package's modules this file imports, anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules]
            names = subs or [node.module]  # (`from package import module` imports that module)
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, modules) - {m} for m, p in modules.items()}


def _layer(module: str) -> int:
    best, rank = -1, None
    for n, names in enumerate(LAYERS):
        for prefix in names:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), n
    assert rank is not None, f"{module} is in no layer of {__file__}"
    return rank


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_circle():
    graph = _graph()
    assert len(graph) > 50 and graph["sginit_ros.engine"]  # (the walk sees the package)
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_module_imports_a_higher_layer():
    upward = [(m, d) for m, deps in _graph().items() for d in deps
              if d != "sginit_ros" and _layer(d) > _layer(m) and not d.startswith(m + ".")]
    assert upward == []


def test_only_ros_imports_rclpy_and_the_message_packages():
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        if "ros" in path.relative_to(PACKAGE).parts[:1]:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            offenders += [(path.name, n) for n in names if n.split(".")[0] in ROS_ONLY]
    assert offenders == []


def test_files_stay_small_enough_to_read():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}
    assert len((PACKAGE / "frontend" / "vo.py").read_text().splitlines()) <= MAX_FACADE_LINES
