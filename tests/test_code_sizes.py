"""The size targets of issue 24 (``tools/code_sizes.py``): what lies above them may only become less."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import code_sizes  # noqa: E402

#: Above target today (modules over 500 lines, functions over 60, signatures over 8 parameters).
AT_MOST = {"modules": 0, "functions": 0, "signatures": 0}


def test_no_more_code_above_the_size_targets_than_today():
    over = code_sizes.measure().over()
    counts = {kind: len(table) for kind, table in over.items()}
    assert all(counts[kind] <= AT_MOST[kind] for kind in AT_MOST), (
        f"above the size targets: {counts} (at most {AT_MOST}): {over}")


def test_the_measure_counts_code_lines_and_parameters(tmp_path):
    pkg = tmp_path / "stochsynth"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(61))
    doc = '    """' + "\n".join(["A docstring."] * 30) + '"""\n'
    (pkg / "big.py").write_text(
        "class C:\n    def m(self, a, b, c, d, e, f, g, h, *, i):\n" + "        return a\n"
        + "def long():\n" + doc + body + "\n"
        + "def short():\n" + doc + "    return 1\n" + "\n" * 430, encoding="utf-8")
    sizes = code_sizes.measure(pkg)
    assert sizes.functions["stochsynth/big.py:long"] == 62  # def + 61 lines, the docstring not counted
    assert sizes.functions["stochsynth/big.py:short"] == 2
    assert sizes.signatures["stochsynth/big.py:C.m"] == 9  # self not counted
    over = sizes.over()
    assert set(over["functions"]) == {"stochsynth/big.py:long"}
    assert set(over["signatures"]) == {"stochsynth/big.py:C.m"}
    assert set(over["modules"]) == {"stochsynth/big.py"}
