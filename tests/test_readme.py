"""The README's library example runs as written and reports a certified bound below the closed loop."""

import re
from pathlib import Path

import pytest

from support import upper_confidence

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_readme_library_example_runs(capsys):
    code = re.search(r"## Library\n\n```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    result, runs = namespace["result"], namespace["runs"]
    assert result.certified and "D" not in code.split("GridLayers(")[1].split(")")[0]  # D comes from the similarity
    bound = result.probability([-4.0, 4.0])
    assert 0.1 < bound <= upper_confidence(runs.successes, runs.runs)
    assert "certified lower bound" in capsys.readouterr().out


@pytest.mark.slow
def test_readme_nonlinear_example_runs():
    text = README.read_text(encoding="utf-8")
    head = re.search(r"## Library\n\n```python\n(.*?)```", text, re.S).group(1).split("\n")[:2]  # the imports
    code = re.search(r"A nonlinear system, in Python.*?\n\n```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile("\n".join(head) + "\n" + code, str(README), "exec"), namespace)
    result = namespace["result"]
    assert result.certified and 0.5 < result.probability([-1.0, 1.0]) < 0.8  # the closed loop is about 0.8
