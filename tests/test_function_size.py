"""Function sizes in ``src/sfdia``: none longer than :data:`MAX_LINES` lines or with more than
:data:`MAX_PARAMS` parameters unless its docstring says why.

The reason is a line of the docstring that begins with :data:`MARKER` (``Long on purpose:``)
followed by the reason itself, placed right after the docstring's summary (a click command puts
it after a ``\\f`` line so that ``--help`` does not show it); ``docs/architecture.md``,
"Function sizes", states the rule. A function is counted from its ``def`` (decorators not
included) to its last line, docstring and comments included; parameters are the positional,
positional-only and keyword-only ones (``*args`` / ``**kwargs`` not counted), a method's
``self`` / ``cls`` not counted. A reason on a function within both limits is stale and fails
too, so that the marked functions stay the ones that need it.
"""

from __future__ import annotations

import ast
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "sfdia"

MAX_LINES = 80
MAX_PARAMS = 12
MARKER = "Long on purpose:"
_REASON = re.compile(r"^\s*" + re.escape(MARKER) + r"\s*\S")


@dataclass(frozen=True)
class Size:
    """One function: where it is, its qualified name, its length in lines, its parameter count,
    and whether its docstring states a reason."""

    path: str
    line: int
    name: str
    lines: int
    params: int
    reason: bool

    @property
    def over(self) -> bool:
        return self.lines > MAX_LINES or self.params > MAX_PARAMS

    def __str__(self) -> str:
        return f"{self.path}:{self.line} {self.name} ({self.lines} lines, {self.params} parameters)"


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef, method: bool) -> int:
    a = fn.args
    k = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
    first = (a.posonlyargs + a.args)[:1]
    if method and first and first[0].arg in ("self", "cls"):
        k -= 1
    return k


def _has_reason(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    doc = ast.get_docstring(fn) or ""
    return any(_REASON.match(line) for line in doc.splitlines())


def sizes(source: str, path: str = "<source>") -> list[Size]:
    """Every function and method of ``source``, nested ones included, with its size."""
    out: list[Size] = []

    def visit(node: ast.AST, prefix: str, in_class: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = prefix + child.name
                out.append(Size(path, child.lineno, name, child.end_lineno - child.lineno + 1,
                                _params(child, in_class), _has_reason(child)))
                visit(child, name + ".", False)
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".", True)
            else:
                visit(child, prefix, in_class)

    visit(ast.parse(source), "", False)
    return out


def library_sizes() -> list[Size]:
    files = sorted(SRC.rglob("*.py"))
    assert files, f"no sources under {SRC}"
    return [s for p in files
            for s in sizes(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))]


def test_every_long_function_of_the_library_says_why() -> None:
    bad = [s for s in library_sizes() if s.over and not s.reason]
    assert not bad, (f"{len(bad)} function(s) over {MAX_LINES} lines or {MAX_PARAMS} parameters "
                     f"without a '{MARKER} <why>' line in their docstring (split them, or say "
                     "why not):\n" + "\n".join(f"  {s}" for s in bad))


def test_no_stale_reason() -> None:
    stale = [s for s in library_sizes() if s.reason and not s.over]
    assert not stale, (f"'{MARKER}' on function(s) within {MAX_LINES} lines and {MAX_PARAMS} "
                       "parameters (remove the line):\n" + "\n".join(f"  {s}" for s in stale))


# --- the counting itself ------------------------------------------------------------------------
def _function(name: str, n_params: int, body_lines: int, doc: str = "", method: bool = False
              ) -> str:
    params = (["self"] if method else []) + [f"p{i}" for i in range(n_params)]
    lines = [f"def {name}({', '.join(params)}):", f'    """{doc}"""' if doc else "    pass"]
    lines += ["    x = 1"] * (body_lines - 1)
    return "\n".join(lines) + "\n"


def test_the_limits_are_counted_as_documented() -> None:
    # 80 lines and 12 parameters pass; one more line or one more parameter is over
    src = (_function("at_limit", 12, 79) + _function("too_long", 0, 80)
           + _function("too_many", 13, 1))
    got = {s.name: (s.lines, s.params, s.over) for s in sizes(src)}
    assert got == {"at_limit": (80, 12, False), "too_long": (81, 0, True),
                   "too_many": (2, 13, True)}


def test_self_nested_functions_and_keyword_only_parameters() -> None:
    src = textwrap.dedent("""
        class A:
            def m(self, a, b, /, c, *args, d, e=1, **kw):
                def inner(cls, x):
                    return x
                return inner
            @classmethod
            def c(cls, a):
                return a
    """)
    got = {s.name: s.params for s in sizes(src)}
    # a method's self / cls is not counted, nor are *args / **kw; a function inside a method is
    # no method: its first parameter counts whatever its name
    assert got == {"A.m": 5, "A.m.inner": 2, "A.c": 1}


def test_a_reason_needs_the_marker_and_a_reason() -> None:
    cases = {
        "stated": ("Summary.\n\n    Long on purpose: one keyword per option.", True),
        "after_click_cut": ("Help text.\n\n    \f\n    Long on purpose: click options.", True),
        "empty": ("Summary.\n\n    Long on purpose:", False),
        "other_words": ("Summary.\n\n    This is long on purpose.", False),
        "none": ("", False),
    }
    src = "".join(_function(name, 13, 1, doc) for name, (doc, _) in cases.items())
    got = {s.name: s.reason for s in sizes(src)}
    assert got == {name: ok for name, (_, ok) in cases.items()}

