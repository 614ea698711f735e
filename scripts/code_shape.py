"""The shape of the code: the longest functions and the imports of our own modules made
inside functions, for the before / after tables of a clean-up.

    python scripts/code_shape.py                 # top 10 functions, import count
    python scripts/code_shape.py --top 25 --imports   # and every function-local import
    python scripts/code_shape.py --root OTHER_CHECKOUT

A function's length is ``end_lineno - lineno + 1`` (its docstring included); ``body`` is
what is left without the docstring, blank lines and comment lines. Nested functions count
inside their parent as well as on their own row. An import is "function-local" when an
``import`` of ``sim``, ``carve``, ``calib``, ``protocols`` or ``bench`` (or a relative one)
sits inside a function; each statement counts once.
"""

from __future__ import annotations

import argparse
import ast
import io
import tokenize
from pathlib import Path

#: Our import packages (and the benchmarks).
PACKAGES = ("sim", "carve", "calib", "protocols", "bench")


def _comment_or_blank_lines(source: str) -> set[int]:
    """Line numbers that hold only a comment or nothing."""
    code = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
                            tokenize.ENDMARKER):
            code.update(range(tok.start[0], tok.end[0] + 1))
    return set(range(1, source.count("\n") + 2)) - code


def _own(module: str | None, level: int) -> bool:
    return level > 0 or (module or "").split(".")[0] in PACKAGES


def shape(root: Path):
    """(functions, local_imports): rows (lines, body, parameters, 'path:name') and
    ('path:function:line', module)."""
    functions, local = [], {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            source = path.read_text(encoding="utf-8")
            tree = ast.parse(source)
            empty = _comment_or_blank_lines(source)
            for node in ast.walk(tree):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                lines = set(range(node.lineno, node.end_lineno + 1)) - empty
                doc = node.body[0]
                if isinstance(doc, ast.Expr) and isinstance(getattr(doc, "value", None), ast.Constant) \
                        and isinstance(doc.value.value, str):
                    lines -= set(range(doc.lineno, doc.end_lineno + 1))
                args = node.args
                n_params = len(args.posonlyargs) + len(args.args) + len(args.kwonlyargs)
                functions.append((node.end_lineno - node.lineno + 1, len(lines), n_params, f"{rel}:{node.name}"))
                for sub in ast.walk(node):
                    if isinstance(sub, ast.ImportFrom) and _own(sub.module, sub.level):
                        local.setdefault((rel, sub.lineno), (f"{rel}:{node.name}:{sub.lineno}",
                                                             "." * sub.level + (sub.module or "")))
                    elif isinstance(sub, ast.Import) and any(_own(a.name, 0) for a in sub.names):
                        local.setdefault((rel, sub.lineno), (f"{rel}:{node.name}:{sub.lineno}",
                                                             ", ".join(a.name for a in sub.names)))
    functions.sort(key=lambda row: (-row[0], row[3]))
    return functions, sorted(local.values())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1], help="the checkout")
    parser.add_argument("--top", type=int, default=10, help="how many functions (default 10)")
    parser.add_argument("--imports", action="store_true", help="list every function-local import")
    args = parser.parse_args(argv)
    functions, local = shape(args.root)
    print(f"{'lines':>5s} {'body':>5s} {'params':>6s}  function")
    for lines, body, n_params, name in functions[:args.top]:
        print(f"{lines:5d} {body:5d} {n_params:6d}  {name}")
    by_package: dict[str, int] = {}
    for where, _module in local:
        top = where.split("/")[0]
        by_package[top] = by_package.get(top, 0) + 1
    print(f"function-local imports of our own modules: {len(local)} "
          f"({', '.join(f'{k} {v}' for k, v in sorted(by_package.items()))})")
    if args.imports:
        for where, module in local:
            print(f"  {where}  {module}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
