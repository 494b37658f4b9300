"""The size targets of the library (issue 24): modules, functions and signatures above them.

Usage::

    python tools/code_sizes.py [--top 10]

Targets: no module over 500 lines, no function over 60 lines (its ``def`` to its last line, the
docstring not counted), no signature over 8 parameters (``self``/``cls`` not counted; dataclass
constructors, which are generated, aside).  Prints the largest of each and how many lie above
target; ``tests/test_code_sizes.py`` keeps those counts from growing.
"""

from __future__ import annotations

import argparse
import ast
from dataclasses import dataclass
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "stochsynth"
MODULE_LINES, FUNCTION_LINES, PARAMETERS = 500, 60, 8


@dataclass(frozen=True)
class Sizes:
    """Per module its lines; per function its lines and its parameters (``path:qualname``)."""

    modules: dict[str, int]
    functions: dict[str, int]
    signatures: dict[str, int]

    def over(self) -> dict[str, dict[str, int]]:
        """What lies above target, per kind."""
        return {"modules": {k: v for k, v in self.modules.items() if v > MODULE_LINES},
                "functions": {k: v for k, v in self.functions.items() if v > FUNCTION_LINES},
                "signatures": {k: v for k, v in self.signatures.items() if v > PARAMETERS}}


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    names = [p.arg for p in a.posonlyargs + a.args + a.kwonlyargs]
    names += [p.arg for p in (a.vararg, a.kwarg) if p is not None]
    return len([n for n in names if n not in ("self", "cls")])


def _lines_without_docstring(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    lines = int(fn.end_lineno or fn.lineno) - fn.lineno + 1
    first = fn.body[0] if fn.body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        lines -= int(first.end_lineno or first.lineno) - first.lineno + 1
    return lines


def measure(src: Path = SRC) -> Sizes:
    """The sizes of every module and function under ``src``.

    Parameters
    ----------
    src : Path
    """
    modules, functions, signatures = {}, {}, {}
    for path in sorted(src.rglob("*.py")):
        name = str(path.relative_to(src.parent))
        text = path.read_text(encoding="utf-8")
        modules[name] = len(text.splitlines())
        stack: list[tuple[ast.AST, str]] = [(ast.parse(text), "")]
        while stack:
            node, prefix = stack.pop()
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.ClassDef):
                    stack.append((child, f"{prefix}{child.name}."))
                elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    key = f"{name}:{prefix}{child.name}"
                    functions[key] = _lines_without_docstring(child)
                    signatures[key] = _parameters(child)
                    stack.append((child, f"{prefix}{child.name}."))
    return Sizes(modules, functions, signatures)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=5)
    args = parser.parse_args(argv)
    sizes = measure()
    limits = {"modules": MODULE_LINES, "functions": FUNCTION_LINES, "signatures": PARAMETERS}
    for kind, table in (("modules", sizes.modules), ("functions", sizes.functions), ("signatures", sizes.signatures)):
        largest = sorted(table.items(), key=lambda kv: -kv[1])[: args.top]
        above = sizes.over()[kind]
        print(f"{kind}: {len(above)} above {limits[kind]}; largest: " + ", ".join(f"{k} {v}" for k, v in largest))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
