"""The layer rules of docs/architecture.md, read from its table and checked on the import graph.

Every module of mpajax/ is in exactly one layer; a module imports only from its own layer and those below
(function-local imports included, ``if TYPE_CHECKING:`` blocks left out); layer 0 imports no JAX at module level;
``rig/`` never imports ``identify/``; inside ``identify/`` each module imports only those before it; scripts and
notebooks use the public API only.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest
from test_package import _import_graph

import mpajax

ROOT = Path(mpajax.__file__).parent
REPO = ROOT.parent
_JAX = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax")
IDENTIFY_ORDER = ("logdata", "replay", "static", "dynamic", "scoring", "report", "pipeline")


def _dotted(name: str) -> str:
    """`rig/crc` -> `mpajax.rig.crc`, `mpajax` -> `mpajax`."""
    return "mpajax" if name == "mpajax" else "mpajax." + name.replace("/", ".")


def layer_table(text: str) -> dict[int, list[str]]:
    """{layer: the names in its row's modules cell} from the markdown table under '## Layers'."""
    section = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\|\s*(\d+)\.[^|]*\|([^|]*)\|", line)
        if m:
            rows[int(m.group(1))] = re.findall(r"`([^`]+)`", m.group(2))
    return rows


def assign(modules, table: dict[int, list[str]]) -> tuple[dict[str, int], list[str]]:
    """Each module's layer (explicit names first, then `pkg/*`), and the problems found."""
    problems, layer = [], {}
    explicit = {_dotted(n): k for k, names in table.items() for n in names if not n.endswith("/*")}
    wild = {_dotted(n[:-2]): k for k, names in table.items() for n in names if n.endswith("/*")}
    for name in sorted(set(explicit) - set(modules)):
        problems.append(f"{name} is in the layer table but not in the package")
    for name in sorted(set(wild) - set(modules)):
        problems.append(f"{name}/* is in the layer table but is not a package")
    for m in modules:
        if m in explicit:
            layer[m] = explicit[m]
            continue
        pkgs = [p for p in wild if m.startswith(p + ".") or m == p]
        if pkgs:
            layer[m] = wild[max(pkgs, key=len)]
        else:
            problems.append(f"{m} is in no layer of docs/architecture.md")
    return layer, problems


def violations(graph: dict[str, set[str]], layer: dict[str, int]) -> list[str]:
    """Upward imports, rig -> identify, and identify's internal order."""
    out = []
    for m, deps in sorted(graph.items()):
        for d in sorted(deps):
            if m in layer and d in layer and layer[d] > layer[m]:
                out.append(f"{m} (layer {layer[m]}) imports {d} (layer {layer[d]})")
            if m.startswith("mpajax.rig") and d.startswith("mpajax.identify"):
                out.append(f"{m} imports {d}: rig/ never imports identify/")
            a, b = m.rpartition(".")[2], d.rpartition(".")[2]
            if (m.startswith("mpajax.identify.") and d.startswith("mpajax.identify.") and a in IDENTIFY_ORDER
                    and b in IDENTIFY_ORDER and IDENTIFY_ORDER.index(b) >= IDENTIFY_ORDER.index(a)):
                out.append(f"{m} imports {d}: inside identify/ a module imports only those before it")
    return out


@pytest.fixture(scope="module")
def checked():
    table = layer_table((REPO / "docs" / "architecture.md").read_text())
    graph = _import_graph()
    layer, problems = assign(set(graph), table)
    return table, graph, layer, problems


def test_every_module_has_one_layer(checked):
    table, graph, layer, problems = checked
    assert set(table) == {0, 1, 2, 3, 4}
    names = [n for row in table.values() for n in row]
    assert len(names) == len(set(names)), "a module is listed on two rows"
    assert not problems, "\n".join(problems)


def test_no_module_imports_a_layer_above_its_own(checked):
    _, graph, layer, _ = checked
    assert not (bad := violations(graph, layer)), "\n".join(bad)


def test_the_check_sees_an_injected_upward_import(checked):
    """The checks above can fail: an upward import, a function-local one, and rig -> identify are reported."""
    _, graph, layer, _ = checked
    for m, d in (("mpajax._dynamics", "mpajax._sweep"), ("mpajax._numbers", "mpajax.cli.common"),
                 ("mpajax.rig.bridge", "mpajax.identify.logdata"),
                 ("mpajax.identify.logdata", "mpajax.identify.report")):
        injected = {k: set(v) for k, v in graph.items()}
        injected[m].add(d)
        assert any(m in v and d in v for v in violations(injected, layer)), (m, d)
    code = "def f():\n    from .cli.common import number\n"  # the import walk sees a function-local import
    tree = ast.parse(code)
    assert any(isinstance(n, ast.ImportFrom) and n.module == "cli.common" for n in ast.walk(tree))
    table = layer_table((REPO / "docs" / "architecture.md").read_text())
    _, problems = assign(set(graph) | {"mpajax._unlisted"}, table)
    assert any("mpajax._unlisted is in no layer" in p for p in problems)


def test_layer_zero_imports_no_jax_at_module_level(checked):
    _, _, layer, _ = checked
    bad = []
    for m, k in layer.items():
        if k != 0:
            continue
        f = ROOT.joinpath(*m.split(".")[1:]).with_suffix(".py")
        for node in ast.parse(f.read_text()).body:  # module level only
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            bad += [f"{m} imports {n}" for n in names if n.split(".")[0] in _JAX]
    assert not bad, "\n".join(bad)


def _private_imports(code: str) -> list[str]:
    """mpajax modules a piece of code imports whose dotted name has a private part (``mpajax._sweep``)."""
    out = []
    for node in ast.walk(ast.parse(code)):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mpajax"):
            names += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
        out += [n for n in names if n.split(".")[0] == "mpajax" and any(p.startswith("_") for p in n.split(".")[1:])]
    return out


def test_scripts_and_notebooks_use_the_public_api():
    bad = []
    for f in sorted([*REPO.glob("experiments/*.py"), *REPO.glob("tools/*.py")]):
        bad += [f"{f.relative_to(REPO)}: {n}" for n in _private_imports(f.read_text())]
    for nb in sorted(REPO.glob("notebooks/*.ipynb")):
        for cell in json.loads(nb.read_text())["cells"]:
            if cell["cell_type"] == "code":
                src = "".join(cell["source"])
                src = "\n".join(line for line in src.splitlines() if not line.lstrip().startswith(("%", "!")))
                bad += [f"{nb.relative_to(REPO)}: {n}" for n in _private_imports(src)]
    assert not bad, "private modules imported by scripts or notebooks:\n" + "\n".join(bad)
    assert _private_imports("from mpajax._sweep import sweep\nimport mpajax.rig._x\nfrom mpajax import _style")


def _mpajax_names(text: str) -> list[tuple[str, str | None]]:
    """(module, name) of every ``from mpajax... import name`` (name None: ``import mpajax...``) in a script,
    function-local imports included."""
    out = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "mpajax":
            out += [(node.module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.split(".")[0] == "mpajax"]
    return out


def _missing(module: str, name: str | None) -> str | None:
    import importlib

    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        return f"{module}: {e}"
    if name is None or name == "*" or hasattr(mod, name):
        return None
    try:
        importlib.import_module(f"{module}.{name}")
    except ImportError:
        return f"{module} has no {name}"
    return None


def test_every_name_the_scripts_import_from_mpajax_exists():
    """The benchmarks, experiments, tools and notebooks import only names mpajax has (a script that ran once and
    rotted as the library moved fails here, not in a user's hands)."""
    sources = [(f.relative_to(REPO), f.read_text()) for f in sorted(
        [*REPO.glob("benchmarks/*.py"), *REPO.glob("experiments/*.py"), *REPO.glob("tools/*.py")])]
    for nb in sorted(REPO.glob("notebooks/*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        src = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        sources.append((nb.relative_to(REPO), "\n".join(line for line in src.splitlines()
                                                       if not line.lstrip().startswith(("%", "!")))))
    bad = [f"{path}: {m}" for path, text in sources for m in (_missing(*n) for n in _mpajax_names(text)) if m]
    assert not bad, "names imported from mpajax that it does not have:\n" + "\n".join(bad)
    assert _missing("mpajax._sweep", "window_times") and _missing("mpajax", "Params") is None
