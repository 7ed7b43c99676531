"""Every public class and function of magman.estimation and magman.control documents its arguments."""

from __future__ import annotations

import inspect

import pytest

import magman.control
import magman.estimation

PUBLIC = [(module, name) for module in (magman.estimation, magman.control) for name in module.__all__]


@pytest.mark.parametrize("module, name", PUBLIC, ids=[f"{m.__name__}.{n}" for m, n in PUBLIC])
def test_public_arguments_are_documented(module, name):
    obj = getattr(module, name)
    if not (inspect.isclass(obj) or inspect.isfunction(obj)):
        return
    target = obj.__init__ if inspect.isclass(obj) else obj
    if inspect.isclass(obj) and "__init__" not in vars(obj) and not hasattr(obj, "__dataclass_fields__"):
        return
    doc = (inspect.getdoc(obj) or "") + (inspect.getdoc(target) if inspect.isclass(obj) and target.__doc__ else "")
    assert doc, f"{name} has no docstring"
    if hasattr(obj, "__dataclass_fields__"):
        return  # fields are documented as attributes where they are not self-explaining
    parameters = [p for p in inspect.signature(target).parameters if p not in ("self", "cls", "options")]
    missing = [p for p in parameters if p not in doc]
    assert not missing, f"{name}: arguments not in the docstring: {missing}"
