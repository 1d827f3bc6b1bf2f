"""The package's layering: no import cycle inside mpsjax/ (every import counts, at module level or
inside a function), no function-local import of another mpsjax module (they hid cycles), no
function longer than 80 lines, and no process-wide side effect of importing the package."""
import ast
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "mpsjax"


def _modules():
    return {".".join(f.relative_to(ROOT).with_suffix("").parts).replace(".__init__", ""): f
            for f in PKG.rglob("*.py")}


def _imports(mods, name, path, tree=None):
    """(imported mpsjax module, ast node) of every import in the module ``name``."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(tree or ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            for cand in [base] + [f"{base}.{a.name}" for a in node.names]:
                if cand in mods and cand not in (name, "mpsjax"):
                    yield cand, node
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in mods and a.name not in (name, "mpsjax"):
                    yield a.name, node


def import_graph():
    mods = _modules()
    return {m: {c for c, _ in _imports(mods, m, f)} for m, f in mods.items()}


def cycles(graph):
    """Every elementary cycle found by a depth-first search, as 'a -> b -> a' strings."""
    found, state = set(), {}

    def visit(u, path):
        state[u] = "open"
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                found.add(" -> ".join(path[path.index(v):] + [v]))
            elif v not in state:
                visit(v, path + [v])
        state[u] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == {"a -> b -> c -> a"}
    assert cycles({"a": {"b"}, "b": set()}) == set()


def test_no_import_cycle_inside_the_package():
    graph = import_graph()
    assert "mpsjax.driver" in graph and "mpsjax.errors" in graph
    assert not cycles(graph), sorted(cycles(graph), key=len)


def test_no_function_local_import_of_a_package_module():
    mods = _modules()
    local = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        package_imports = {id(node) for _, node in _imports(mods, name, path, tree)}
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                local += [f"{path.name}:{node.lineno} in {fn.name}" for node in ast.walk(fn)
                          if id(node) in package_imports]
    assert not local, local


def test_no_function_is_longer_than_80_lines():
    long = []
    for path in PKG.rglob("*.py"):
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = fn.end_lineno - fn.lineno + 1
                if n > 80:
                    long.append(f"{path.name}:{fn.lineno} {fn.name} ({n} lines)")
    assert not long, long


SIDE_EFFECTS = r"""
import json, sys, jax
def now():
    return (jax.config.jax_enable_x64, hasattr(jax, "tree_map"), getattr(jax, "tree_map", None),
            jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
before = now()
import mpsjax
after_pkg = now()
import mpsjax.gas, mpsjax.coupling, mpsjax.sweep, mpsjax.calibration  # noqa: E401
after_gas = now()
lazy = [m for m in ("jax_cfd", "scipy.integrate", "matplotlib", "vtk", "orbax",
                    "optax", "jax_md") if m in sys.modules]
mpsjax.gas.grids.Grid       # the first use of jax-cfd imports it and installs the shims
import jax_cfd.base.grids as grids   # the shims act on jax-cfd's modules only
print(json.dumps(dict(same=[after_pkg == before, after_gas == before, now() == before],
                      x64=before[0], lazy=lazy,
                      cfd_tree_map=grids.jax.tree_map is jax.tree_util.tree_map)))
"""


def test_importing_the_package_changes_nothing_process_wide():
    """After ``import mpsjax`` (and the gas modules) jax_enable_x64, jax.tree_map and the
    compilation cache settings are what they were before (a fresh process, so that other tests'
    settings do not interfere); jax-cfd, scipy's integrators, matplotlib, VTK,
    orbax, optax and jax-md are not imported yet (lazy); once mpsjax uses jax-cfd, jax-cfd
    finds its jax.tree_map."""
    out = subprocess.run([sys.executable, "-c", SIDE_EFFECTS], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["same"] == [True, True, True] and r["x64"] is False and r["cfd_tree_map"], r
    assert r["lazy"] == [], r
