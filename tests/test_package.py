"""The package's shape: what importing it costs, float64, the version."""

import subprocess
import sys


def _run(code: str, **env) -> str:
    import os

    e = os.environ | env
    e.pop("JAX_ENABLE_X64", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=e,
                          timeout=120).stdout.strip()


def test_cli_parser_imports_no_jax():
    # `mpajax --help` builds every subcommand's parser; JAX loads only when a subcommand runs
    code = ("import sys; from mpajax.cli.main import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'equinox', 'diffrax'))))")
    assert _run(code) == "[]"


def test_importing_mpajax_enables_float64_unless_asked_not_to():
    code = "import mpajax, jax.numpy as jnp; print(jnp.asarray(1.0).dtype)"
    assert _run(code) == "float64"
    assert _run("import jax, mpajax, jax.numpy as jnp; print(jnp.asarray(1.0).dtype)") == "float64"
    assert _run(code, MPAJAX_X64="0") == "float32"


def test_version_flag_matches_the_installed_metadata():
    from importlib import metadata

    import mpajax

    out = subprocess.run([sys.executable, "-m", "mpajax.cli", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    assert out.stdout.strip() == f"mpajax {metadata.version('mpajax')}" == f"mpajax {mpajax.__version__}"


def _import_graph() -> dict[str, set[str]]:
    """module -> the package modules it imports, function-local imports included (``if TYPE_CHECKING:``
    blocks run never and are left out; so is the implicit import of a parent package)."""
    import ast
    from pathlib import Path

    import mpajax

    root = Path(mpajax.__file__).parent
    mods = {}
    for f in root.rglob("*.py"):
        parts = ("mpajax",) + f.relative_to(root).with_suffix("").parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = (f, parts[-1] == "__init__")
    graph = {}
    for name, (f, is_pkg) in mods.items():
        package = name if is_pkg else name.rpartition(".")[0]
        tree = ast.parse(f.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"
                for n in ast.walk(node)}
        out = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name in mods}
            elif isinstance(node, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                for a in node.names:  # `from pkg import mod` imports the module pkg.mod
                    sub = f"{target}.{a.name}"
                    out.add(sub if sub in mods else target)
        graph[name] = {m for m in out if m in mods and m != name}
    return graph


def test_the_package_has_no_import_cycle():
    graph = _import_graph()
    assert {"mpajax._simulate", "mpajax.cli.main", "mpajax.identify.dynamic"} <= set(graph)
    assert "mpajax.identify.logdata" in graph["mpajax.identify.dynamic"]  # the walk sees imports
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_reproduce_runs_the_experiments_from_the_package():
    """`mpajax reproduce` starts every experiment as ``python -m mpajax.experiments.NAME`` and never looks
    for the source tree, so it runs from an installed wheel."""
    import importlib
    import inspect
    import re

    import mpajax._reproduce as R

    src = inspect.getsource(R)
    names = set(re.findall(r'_script\("(\w+)"', src)) | {"fig6", "fig10"}  # the two maps go through sweep_result
    assert {"fig6", "fig10", "stability", "boundaries", "lyapunov", "continuation"} <= names
    for name in names:
        assert callable(importlib.import_module(f"mpajax.experiments.{name}").main), name
    assert "parents[" not in src and '"experiments"' not in src


def test_public_functions_annotate_every_parameter():
    """The package says `Typing :: Typed`: every function exported by mpajax (its __all__), mpajax.rig,
    mpajax.identify and mpajax.plotting annotates each of its parameters (self and cls excepted), jitted ones
    through the function they wrap."""
    import importlib
    import inspect

    import mpajax

    missing = []
    for name in ("mpajax", "mpajax.rig", "mpajax.identify", "mpajax.plotting"):
        mod = importlib.import_module(name)
        public = getattr(mod, "__all__", None) or [n for n in vars(mod) if not n.startswith("_")]
        for attr in public:
            obj = getattr(mod, attr)
            if inspect.isclass(obj) or inspect.ismodule(obj) or not callable(obj):
                continue
            fn = inspect.unwrap(obj)
            if not inspect.isfunction(fn):
                continue
            bare = [p.name for p in inspect.signature(fn).parameters.values()
                    if p.name not in ("self", "cls") and p.annotation is inspect.Parameter.empty]
            if bare:
                missing.append(f"{name}.{attr}({', '.join(bare)})")
    assert mpajax.simulate in [getattr(mpajax, n) for n in mpajax.__all__], "the check sees the exports"
    assert not missing, "parameters without annotations:\n" + "\n".join(sorted(set(missing)))
