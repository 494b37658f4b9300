"""Every exported callable documents its parameters (in the style of python-control's docstrings test).

For each name in ``__all__`` of ``stochsynth`` and of its sub-packages: a function, or a class's
constructor and public methods, must have a docstring whose numpydoc ``Parameters`` section names
every parameter of the signature (``self``/``cls`` excepted; ``*args``/``**kwargs`` by their name).
"""

import importlib
import inspect
import re

import pytest

PACKAGES = ["stochsynth", "stochsynth.model", "stochsynth.spec", "stochsynth.similarity", "stochsynth.abstraction",
            "stochsynth.roadmap", "stochsynth.export",
            "stochsynth.synthesis", "stochsynth.controller", "stochsynth.simulation", "stochsynth.report",
            "stochsynth.workflow"]


def documented_parameters(doc: str, sections=("Parameters",)) -> set[str]:
    """Names in the given numpydoc sections (``a, b : type`` lines; ``*args``/``**kw`` bare)."""
    doc = inspect.cleandoc(doc or "")
    names = set()
    for section in sections:
        m = re.search(rf"(^|\n){section}\n-+\n(.*?)(\n[A-Z][A-Za-z ]+\n-+\n|\Z)", doc, re.S)
        if not m:
            continue
        for line in m.group(2).splitlines():
            head = re.match(r"^([\*\w][\w, \*]*?)\s*(:|$)", line)
            if head and head.group(1).strip():
                for name in head.group(1).split(","):
                    names.add(name.strip().lstrip("*"))
    return names


def signature_parameters(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values() if p.name not in ("self", "cls")]


def exported():
    seen = set()
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            if inspect.isclass(obj):
                if issubclass(obj, BaseException):
                    continue
                init = obj.__dict__.get("__init__")
                if init is not None and signature_parameters(init):
                    # a class documents its constructor (dataclasses: their fields) in its own docstring
                    yield f"{pkg}.{name}", obj.__doc__ or "", signature_parameters(init)
                for meth_name, meth in vars(obj).items():
                    if meth_name.startswith("_") or not inspect.isfunction(meth):
                        continue
                    params = signature_parameters(meth)
                    if params:
                        yield f"{pkg}.{name}.{meth_name}", meth.__doc__ or "", params
                for meth_name, meth in vars(obj).items():
                    if isinstance(meth, classmethod) and not meth_name.startswith("_"):
                        params = signature_parameters(meth.__func__)
                        if params:
                            yield f"{pkg}.{name}.{meth_name}", meth.__func__.__doc__ or "", params
            elif inspect.isfunction(obj):
                yield f"{pkg}.{name}", obj.__doc__ or "", signature_parameters(obj)


CASES = list(exported())


@pytest.mark.parametrize("name, doc, params", CASES, ids=[c[0] for c in CASES])
def test_every_parameter_is_documented(name, doc, params):
    assert doc.strip(), f"{name} has no docstring"
    missing = [p for p in params if p not in documented_parameters(doc, ("Parameters", "Attributes"))]
    assert not missing, f"{name}: parameters {missing} are not in its docstring's Parameters section"


def test_the_check_sees_a_missing_parameter():
    def f(a, b):
        """Doc.

        Parameters
        ----------
        a : int
        """

    assert documented_parameters(f.__doc__) == {"a"}
    assert [p for p in signature_parameters(f) if p not in documented_parameters(f.__doc__)] == ["b"]
