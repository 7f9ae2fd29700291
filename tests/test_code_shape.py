"""The shape of the code the next engineer carries on (counted with ``ast`` and ``tokenize``):
no function over 80 lines, no class over 20 methods, no function or compiled kernel with more
than 15 parameters, and no six statements of the same shape in two places of ``src/``
(names, numbers and strings aside; declarations, imports, constants and table entries are
not statements of logic)."""

from __future__ import annotations

import ast
import collections
import io
import keyword
import tokenize

from conftest import SRC

MAX_LINES, MAX_METHODS, MAX_PARAMS, RUN = 80, 20, 15, 6
COMMON = 8          # a run of this many places or more is an idiom, not a copy


def _modules():
    return sorted((SRC / "qafttc_mav").rglob("*.py"))


def _params(fn: ast.FunctionDef) -> int:
    a = fn.args
    n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
    return n - (1 if a.args and a.args[0].arg in ("self", "cls") else 0)


def _shape_counts() -> list[str]:
    out = []
    for path in _modules():
        rel = path.relative_to(SRC)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES:
                    out.append(f"{rel}:{node.lineno} {node.name}: {lines} lines")
                if _params(node) > MAX_PARAMS:
                    out.append(f"{rel}:{node.lineno} {node.name}: {_params(node)} parameters")
            elif isinstance(node, ast.ClassDef):
                n = sum(isinstance(b, (ast.FunctionDef, ast.AsyncFunctionDef)) for b in node.body)
                if n > MAX_METHODS:
                    out.append(f"{rel}:{node.lineno} class {node.name}: {n} methods")
    return out


def test_no_long_function_big_class_or_long_signature():
    assert not _shape_counts()


def _statement_shapes(text: str) -> list[tuple[int, str]]:
    """(line, shape) of each line of logic: names -> N, numbers -> 0, strings -> S."""
    shape: dict[int, list[str]] = {}
    skip = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
            tokenize.ENDMARKER)
    for t in tokenize.generate_tokens(io.StringIO(text).readline):
        if t.type in skip:
            continue
        if t.type == tokenize.NAME:
            v = t.string if keyword.iskeyword(t.string) else "N"
        else:
            v = {tokenize.NUMBER: "0", tokenize.STRING: "S"}.get(t.type, t.string)
        shape.setdefault(t.start[0], []).append(v)
    out = []
    for line, toks in sorted(shape.items()):
        s = " ".join(toks)
        if _not_logic(s):
            continue
        out.append((line, s))
    return out


def _not_logic(s: str) -> bool:
    toks = s.split()
    if s.startswith(("N : ", "import ", "from ", "@ ")) or s == "S":
        return True                      # a declaration, an import, a decorator, a docstring
    if toks[0] == "N" and len(toks) > 1 and toks[1] == "=" and \
            set(toks) <= {"N", "=", "0", "S", "-", "(", ")", ",", "*", "."}:
        return True                      # a named constant
    if s.endswith(",") and ":" in toks and not any(keyword.iskeyword(t) for t in toks):
        return True                      # an entry of a table (a dict literal)
    return len(toks) <= 2 and all(t in "()[]{}:,.=" or t in ("N", "S", "0") for t in toks)


def repeated_runs(files: dict[str, str], run: int = RUN) -> list[str]:
    """Pairs of places (file:first-last) that share ``run`` lines of logic of the same shape."""
    index = collections.defaultdict(list)
    for name, text in files.items():
        lines = _statement_shapes(text)
        for i in range(len(lines) - run + 1):
            key = tuple(s for _, s in lines[i:i + run])
            index[key].append((name, lines[i][0], lines[i + run - 1][0]))
    pairs = set()
    for places in index.values():
        if 1 < len(places) < COMMON:
            for a in places:
                for b in places:
                    if a < b and not (a[0] == b[0] and b[1] <= a[2]):     # not overlapping
                        pairs.add(f"{a[0]}:{a[1]}-{a[2]} ~ {b[0]}:{b[1]}-{b[2]}")
    return sorted(pairs)


def test_no_logic_is_written_twice():
    files = {str(p.relative_to(SRC)): p.read_text() for p in _modules()}
    assert not repeated_runs(files)


def test_the_repetition_check_sees_a_copy_with_other_names():
    """The check can fail: a loop copied with other names is found, a single one is not."""
    one = ("def f(L, X, n, q):\n    for i in range(n):\n        for k in range(i):\n"
           "            a = L[i, k]\n            for c in range(q):\n"
           "                X[i, c] -= a * X[k, c]\n        d = 1.0 / L[i, i]\n"
           "        for c in range(q):\n            X[i, c] *= d\n")
    two = one.replace("def f", "def g").replace("a =", "b =").replace("a *", "b *")
    assert repeated_runs({"one.py": one}) == []
    found = repeated_runs({"one.py": one, "two.py": two})
    assert "one.py:1-6 ~ two.py:1-6" in found
    assert all(p.startswith("one.py") and "~ two.py" in p for p in found)
