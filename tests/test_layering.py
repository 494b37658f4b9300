"""The package order of docs/architecture.md holds in the code: a package imports only packages to its left.

Every import is read from the source (top level, under ``TYPE_CHECKING`` and inside functions),
relative ones resolved against the importing module.  The exceptions are listed here with their
reason, and the test fails when one disappears without the list being updated, as well as when
a new one appears; imports of another package's private modules may only become fewer.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "stochsynth"

#: Left to right: a package may import only those to its left (the shared helpers first).
ORDER = ["errors", "_numerics", "_validation", "_options", "_allocator", "_threads", "_provenance", "_progress", "_memory",
         "model", "spec", "similarity",
         "abstraction", "roadmap", "export",
         "synthesis", "controller", "simulation", "report", "workflow", "cli", "__init__"]

#: Imports against the order that are known, with the reason they are still there.
EXCEPTIONS = {
    ("synthesis", "controller"): "SynthesisResult.controller()/save() and PointStart.controller()/save() build the "
                                 "refined controller and its file in one call (lazy imports; issue 24)",
}

#: Imports of another package's private modules (``from ..abstraction._grid import Grid``): only fewer.
PRIVATE_REACH_INS_AT_MOST = 0


def _package(parts: tuple[str, ...]) -> str:
    head = parts[0]
    return head.removesuffix(".py")


def _imports():
    """``(importing package, imported package, imported module path, file)`` for every import."""
    for path in SRC.rglob("*.py"):
        parts = path.relative_to(SRC).with_suffix("").parts
        here = _package(parts)
        package = parts[:-1]  # the package a relative import starts from
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets: list[tuple[str, ...]] = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[:len(package) - (node.level - 1)]
                    module = tuple(node.module.split(".")) if node.module else ()
                    targets.append(base + module)
                elif node.module and node.module.split(".")[0] == "stochsynth":
                    targets.append(tuple(node.module.split(".")[1:]))
            elif isinstance(node, ast.Import):
                targets += [tuple(a.name.split(".")[1:]) for a in node.names if a.name.split(".")[0] == "stochsynth"]
            for target in targets:
                if target:
                    yield here, _package(target), target, path


def test_every_import_goes_to_the_left_except_the_listed_ones():
    unknown = sorted({pkg for here, there, _, _ in _imports() for pkg in (here, there) if pkg not in ORDER})
    assert not unknown, f"packages missing from ORDER: {unknown}"
    backward: dict[tuple[str, str], list[str]] = {}
    for here, there, _, path in _imports():
        if there != here and ORDER.index(there) > ORDER.index(here):
            backward.setdefault((here, there), []).append(str(path.relative_to(SRC)))
    new = {edge: files for edge, files in backward.items() if edge not in EXCEPTIONS}
    assert not new, f"imports against the package order {ORDER}: {new}"
    gone = set(EXCEPTIONS) - set(backward)
    assert not gone, f"listed exceptions no longer in the code (remove them from EXCEPTIONS): {sorted(gone)}"


def test_private_modules_of_other_packages_are_reached_into_no_more_often():
    reach_ins = [(str(path.relative_to(SRC)), ".".join(target)) for here, there, target, path in _imports()
                 if there != here and any(p.startswith("_") and p != "__init__" for p in target[1:])]
    assert len(reach_ins) <= PRIVATE_REACH_INS_AT_MOST, (
        f"{len(reach_ins)} imports of other packages' private modules (at most {PRIVATE_REACH_INS_AT_MOST}): "
        "import the package's public names instead")


def test_the_order_is_the_one_the_architecture_document_states():
    text = (SRC.parents[1] / "docs" / "architecture.md").read_text(encoding="utf-8")
    packages = [p for p in ORDER if not p.startswith("_") and p != "errors"]
    assert " -> ".join(packages) in text


def test_the_architecture_document_lists_every_public_name_of_every_package():
    """docs/architecture.md's table names each package's ``__all__`` in its public-names column."""
    import importlib
    import re

    text = (SRC.parents[1] / "docs" / "architecture.md").read_text(encoding="utf-8")
    rows = {}
    for line in text.splitlines():
        found = re.match(r"\| `(stochsynth\.\w+)` \|", line)
        if found:
            rows[found.group(1)] = set(re.findall(r"`([A-Za-z_][\w.]*)`", line.split(" | ")[2]))
    packages = [p for p in ORDER if not p.startswith("_") and p not in ("errors", "__init__")]
    assert sorted(rows) == sorted(f"stochsynth.{p}" for p in packages)
    missing = {name: sorted(set(getattr(importlib.import_module(name), "__all__", ())) - listed)
               for name, listed in rows.items()}
    assert not any(missing.values()), f"public names the architecture table does not list: {missing}"

