"""One option, one Literal and one default (issue 24): every public keyword that takes one of a
few strings is typed by a ``Literal`` of ``stochsynth._options``, its default is one of the
Literal's values, and where ``_options`` names a default for the option the signature uses it.

The scan reads the signatures of every name each package exports (classes: ``__init__`` and
public methods); a parameter with a string default must carry such an annotation unless it is
free text (a name, a description, a prefix).
"""

import importlib
import inspect
import typing

import pytest

from stochsynth import _options

PACKAGES = ["stochsynth", "stochsynth.model", "stochsynth.spec", "stochsynth.similarity", "stochsynth.abstraction",
            "stochsynth.roadmap", "stochsynth.export",
            "stochsynth.synthesis", "stochsynth.controller", "stochsynth.simulation", "stochsynth.report",
            "stochsynth.workflow"]
#: Parameters whose string is free text, not a choice.
FREE_TEXT = {"name", "description", "what", "prefix", "source"}
#: Options whose default differs on purpose between functions (each exporter writes its own format).
OWN_DEFAULTS = {"flavour"}
#: Option name -> the name of its default in _options, where the two are not NAME / DEFAULT_NAME.
DEFAULT_NAMES = {"method": None, "tube": "DEFAULT_TUBE", "sampler": "DEFAULT_SAMPLER", "kernel": "DEFAULT_KERNEL",
                 "convolution": "DEFAULT_CONVOLUTION", "infeasible_switch": "DEFAULT_INFEASIBLE_SWITCH",
                 "evaluation": "DEFAULT_EVALUATION", "switching": "DEFAULT_SWITCHING", "relation": "DEFAULT_RELATION",
                 "waypoint_operator": "DEFAULT_WAYPOINT_OPERATOR", "operator": "DEFAULT_WAYPOINT_OPERATOR"}


def _public_callables():
    seen = set()
    for package in PACKAGES:
        module = importlib.import_module(package)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if inspect.isclass(obj):
                members = [("__init__", obj.__init__)] + [(k, v) for k, v in vars(obj).items()
                                                          if inspect.isfunction(v) and not k.startswith("_")]
                for member, fn in members:
                    key = (obj.__module__, obj.__qualname__, member)
                    if key not in seen:
                        seen.add(key)
                        yield f"{obj.__qualname__}.{member}", fn
            elif callable(obj):
                key = (getattr(obj, "__module__", ""), getattr(obj, "__qualname__", name), "")
                if key not in seen:
                    seen.add(key)
                    yield name, obj


def _string_options():
    out = []
    for label, fn in _public_callables():
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            continue
        for p in sig.parameters.values():
            if isinstance(p.default, str) and p.name not in FREE_TEXT:
                out.append((label, p))
    return out


OPTIONS = _string_options()


def test_the_scan_finds_the_options_it_is_about():
    names = {p.name for _, p in OPTIONS}
    assert {"kernel", "convolution", "tube", "flavour", "infeasible_switch", "method", "evaluation"} <= names


@pytest.mark.parametrize("label, parameter", OPTIONS, ids=[f"{label}({p.name})" for label, p in OPTIONS])
def test_a_string_option_is_a_literal_of_the_options_module_with_its_one_default(label, parameter):
    annotation = parameter.annotation
    alias = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    literal = getattr(_options, alias, None)
    assert literal is not None and typing.get_origin(literal) is typing.Literal, (
        f"{label}: option {parameter.name!r} is annotated {annotation!r}, not a Literal of stochsynth._options")
    assert parameter.default in typing.get_args(literal), (
        f"{label}: default {parameter.default!r} of {parameter.name!r} is none of {typing.get_args(literal)}")
    if parameter.name in OWN_DEFAULTS:
        return
    default_name = DEFAULT_NAMES.get(parameter.name, f"DEFAULT_{parameter.name.upper()}")
    if parameter.name == "method":  # two different options share the word: the Literal names the default
        default_name = {"GainMethod": "DEFAULT_GAIN_METHOD", "IntervalMethod": "DEFAULT_INTERVAL"}.get(alias)
    if default_name is not None and hasattr(_options, default_name):
        assert parameter.default == getattr(_options, default_name), (
            f"{label}: {parameter.name!r} defaults to {parameter.default!r}, the project's default is "
            f"{getattr(_options, default_name)!r}")
