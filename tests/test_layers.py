"""The import graph of ``src/sfdia``: no cycle between files or packages, no import that runs back
up the layers, every function-level import listed (``docs/architecture.md``).

The graph is read from the source with :mod:`ast`, every import counted wherever it stands (at
the top of a module, inside a function, under ``if TYPE_CHECKING``): a function-level import
cannot hide a cycle. ``from pkg import name`` is an edge to ``pkg.name`` where that is a module,
else to ``pkg``; importing a module is not counted as importing its parent package's
``__init__``. :data:`LAYERS` is the one table of allowed directions; ``docs/architecture.md``
shows it and :func:`test_the_documented_layers_are_the_tested_ones` keeps the two equal.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
DOC = ROOT / "docs" / "architecture.md"

#: The packages of sfdia from the ground up (a top-level module counts as a package). A package
#: may import only packages of a LOWER layer: not its peers in the same layer, never a higher one.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("sfdia", "errors", "_jitcache"),
    ("provenance", "fleet", "rates"),
    ("electrical",),
    ("signals",),
    ("faults", "nets"),
    ("io",),
    ("j1939", "scheme", "synthetic"),
    ("plant", "training"),
    ("realtime", "evaluation"),
    ("obd",),
    ("demo",),
    ("cli",),
    ("__main__",),
)

#: Packages whose every module may import inside functions without being listed: the CLI imports
#: each sub-command's library modules only when that command runs (``sfdia --help`` stays fast).
LAZY_BY_DESIGN = ("cli",)


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` (module names) at ``line`` of ``path``; ``nested``: inside a
    function or class body rather than at the top of the module."""

    source: str
    target: str
    path: Path
    line: int
    nested: bool


def modules(src: Path, top: str) -> dict[str, Path]:
    """Module name -> file of every ``.py`` under ``src/top`` (a package's ``__init__.py`` is
    the package's name)."""
    out = {}
    for p in sorted((src / top).rglob("*.py")):
        parts = list(p.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def _resolve(name: str, known: Mapping[str, Path]) -> str | None:
    """The longest known module that ``name`` is or is inside of (``a.b.C`` -> ``a.b``)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _walk(node: ast.AST, nested: bool = False) -> Iterable[tuple[ast.AST, bool]]:
    for child in ast.iter_child_nodes(node):
        yield child, nested
        inner = nested or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef
                                     | ast.ClassDef | ast.Lambda)
        yield from _walk(child, inner)


def import_edges(src: Path, top: str) -> list[Edge]:
    """Every import of a module of ``top`` by another, read from the source."""
    known = modules(src, top)
    edges = []
    for mod, path in known.items():
        is_pkg = path.name == "__init__.py"
        for node, nested in _walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's package, one level up per dot
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg = pkg[: len(pkg) - node.level + 1]
                    base = ".".join([*pkg, base] if base else pkg)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                           for a in node.names]
            for t in targets:
                hit = _resolve(t, known) if t.split(".")[0] == top else None
                if hit is not None and hit != mod:
                    edges.append(Edge(mod, hit, path, node.lineno, nested))
    return edges


def package_of(module: str) -> str:
    """``sfdia.io.canlog`` -> ``io``; ``sfdia.errors`` -> ``errors``; ``sfdia`` -> ``sfdia``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    nodes = sorted(set(graph) | {w for ws in graph.values() for w in ws})

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)
    return found


def file_graph(edges: Sequence[Edge]) -> dict[str, set[str]]:
    g: dict[str, set[str]] = {}
    for e in edges:
        g.setdefault(e.source, set()).add(e.target)
    return g


def package_graph(edges: Sequence[Edge]) -> dict[str, set[str]]:
    g: dict[str, set[str]] = {}
    for e in edges:
        a, b = package_of(e.source), package_of(e.target)
        if a != b:
            g.setdefault(a, set()).add(b)
    return g


def layer_violations(edges: Sequence[Edge], layers: Sequence[Sequence[str]],
                     root: Path) -> list[str]:
    """One line per import that does not run strictly down the layers, and per package that is
    in no layer."""
    level = {p: k for k, layer in enumerate(layers) for p in layer}
    out = []
    for e in edges:
        a, b = package_of(e.source), package_of(e.target)
        if a == b:
            continue
        where = f"{e.path.relative_to(root)}:{e.line}"
        for p in (a, b):
            if p not in level:
                out.append(f"{where}: package {p!r} is in no layer of LAYERS")
        if a in level and b in level and level[a] <= level[b]:
            how = "in the same layer as" if level[a] == level[b] else "in a higher layer than"
            out.append(f"{where}: {e.source} imports {e.target}: {b} is {how} {a}")
    return sorted(set(out))


def unlisted_nested(edges: Sequence[Edge], listed: Iterable[str],
                    exempt: Iterable[str] = LAZY_BY_DESIGN) -> list[str]:
    """Modules with a function-level import that the list does not name."""
    ok = set(listed)
    free = set(exempt)
    return sorted({e.source for e in edges
                   if e.nested and e.source not in ok and package_of(e.source) not in free})


def _doc_section(title: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert m, f"{DOC.name}: no section '## {title}'"
    return m.group(1)


def documented_layers() -> list[tuple[str, ...]]:
    """The layer table of ``docs/architecture.md`` (``| layer | packages |`` rows, top first)."""
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*([^|]+)\|", _doc_section("Layers"), re.M)
    by = {int(k): tuple(re.findall(r"`([\w.]+)`", names)) for k, names in rows}
    return [by[k] for k in sorted(by)]


def documented_lazy_modules() -> list[str]:
    """The modules named in the first column of the function-level import table."""
    return re.findall(r"^\|\s*`(sfdia[\w.]*)`\s*\|", _doc_section("Function-level imports"),
                      re.M)


# --- the real tree --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_edges(SRC, "sfdia")


def test_no_cycle_between_files(edges):
    assert cycles(file_graph(edges)) == []


def test_no_cycle_between_packages(edges):
    assert cycles(package_graph(edges)) == []


def test_every_import_runs_down_the_layers(edges):
    assert layer_violations(edges, LAYERS, ROOT) == []


def test_every_package_has_a_layer_and_every_layer_a_package():
    placed = [p for layer in LAYERS for p in layer]
    assert len(placed) == len(set(placed)), "a package in two layers"
    present = {package_of(m) for m in modules(SRC, "sfdia")}
    assert present == set(placed)


def test_the_documented_layers_are_the_tested_ones():
    assert documented_layers() == list(LAYERS)


def test_function_level_imports_are_listed(edges):
    assert unlisted_nested(edges, documented_lazy_modules()) == []


def test_the_protocol_and_the_live_loop_are_apart():
    """The issue this layout answers: the J1939 protocol outside the live loop, the CAN-log
    readers protocol-free, the terminal view in the CLI."""
    known = modules(SRC, "sfdia")
    realtime = {m.rsplit(".", 1)[1] for m in known if m.startswith("sfdia.realtime.")}
    assert realtime == {"bus", "encoder", "gateway", "liverun", "loops", "monitor", "port",
                        "run", "sampler", "stats", "statuslog"}
    for m in ("ids", "codec", "channels", "fmi", "dm1", "transport", "address", "pgn_names",
              "published", "logtable", "loginfo", "logconfig"):
        assert f"sfdia.j1939.{m}" in known
    assert (SRC / "sfdia" / "j1939" / "sfdia_j1939.dbc").is_file()


# --- the checker on small fake trees ----------------------------------------------------------

def _tree(tmp_path: Path, files: Mapping[str, str]) -> Path:
    for name, text in files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


FAKE_LAYERS = (("low",), ("mid_a", "mid_b"), ("high",))
FAKE = {
    "pkg/__init__.py": "",
    "pkg/low/__init__.py": "",
    "pkg/low/base.py": "X = 1\n",
    "pkg/mid_a/__init__.py": "from pkg.mid_a.a import A\n",
    "pkg/mid_a/a.py": "from pkg.low.base import X\nfrom . import helper\nA = X\n",
    "pkg/mid_a/helper.py": "import pkg.low.base\n",
    "pkg/mid_b/__init__.py": "",
    "pkg/mid_b/b.py": "from ..low import base\n",
    "pkg/high/__init__.py": "",
    "pkg/high/top.py": "from pkg.mid_a import A\nfrom pkg.mid_b.b import base\n",
}


def test_checker_reads_absolute_relative_and_package_imports(tmp_path):
    src = _tree(tmp_path, FAKE)
    got = {(e.source, e.target) for e in import_edges(src, "pkg")}
    assert got == {
        ("pkg.mid_a", "pkg.mid_a.a"),
        ("pkg.mid_a.a", "pkg.low.base"),
        ("pkg.mid_a.a", "pkg.mid_a.helper"),  # from . import helper
        ("pkg.mid_a.helper", "pkg.low.base"),  # import pkg.low.base
        ("pkg.mid_b.b", "pkg.low.base"),  # from ..low import base
        ("pkg.high.top", "pkg.mid_a"),  # a name of the package's face
        ("pkg.high.top", "pkg.mid_b.b"),
    }
    edges = import_edges(src, "pkg")
    assert layer_violations(edges, FAKE_LAYERS, tmp_path) == []
    assert cycles(file_graph(edges)) == [] and cycles(package_graph(edges)) == []


def test_checker_catches_an_upward_import_hidden_in_a_function(tmp_path):
    files = dict(FAKE)
    files["pkg/low/base.py"] = "X = 1\n\n\ndef f():\n    from pkg.high.top import A\n    return A\n"
    src = _tree(tmp_path, files)
    edges = import_edges(src, "pkg")
    bad = layer_violations(edges, FAKE_LAYERS, tmp_path)
    assert bad == ["pkg/low/base.py:5: pkg.low.base imports pkg.high.top: high is in a higher "
                   "layer than low"]
    # and the circle it closes, between files and between packages
    assert cycles(file_graph(edges)) == [["pkg.high.top", "pkg.low.base", "pkg.mid_a", "pkg.mid_a.a",
                                          "pkg.mid_a.helper", "pkg.mid_b.b"]]
    assert cycles(package_graph(edges)) == [["high", "low", "mid_a", "mid_b"]]
    assert unlisted_nested(edges, [], exempt=()) == ["pkg.low.base"]
    assert unlisted_nested(edges, ["pkg.low.base"], exempt=()) == []


def test_checker_refuses_peers_and_unplaced_packages(tmp_path):
    files = dict(FAKE)
    files["pkg/mid_b/b.py"] = "from pkg.mid_a.a import A\n"
    files["pkg/extra.py"] = "from pkg.low.base import X\n"
    src = _tree(tmp_path, files)
    bad = layer_violations(import_edges(src, "pkg"), FAKE_LAYERS, tmp_path)
    assert bad == [
        "pkg/extra.py:1: package 'extra' is in no layer of LAYERS",
        "pkg/mid_b/b.py:1: pkg.mid_b.b imports pkg.mid_a.a: mid_a is in the same layer as "
        "mid_b",
    ]
