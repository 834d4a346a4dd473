"""The front door: every type a Problem takes and a Solution returns is importable from
``planner``, and every field of each exported dataclass is documented (in its class's
docstring, a base class's, or an attribute docstring under the field)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import re
import sys
import textwrap
import typing

import pytest

import planner

EXPORTED = [getattr(planner, name) for name in planner.__all__]
DATACLASSES = [o for o in EXPORTED if inspect.isclass(o) and dataclasses.is_dataclass(o)]


def _attribute_docs(cls: type) -> set[str]:
    """Fields of ``cls`` (its own body) followed by a string: attribute docstrings."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    documented = set()
    for node, after in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            documented.add(node.target.id)
    return documented


@pytest.mark.parametrize("cls", DATACLASSES, ids=lambda c: c.__name__)
def test_every_field_is_documented(cls: type) -> None:
    words = set()
    for base in cls.__mro__:
        words |= set(re.findall(r"\w+", base.__doc__ or ""))
        if base is not object and dataclasses.is_dataclass(base):
            words |= _attribute_docs(base)
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in words]
    assert not missing, f"{cls.__name__}: fields without a word of documentation: {missing}"


def _project_types(annotation: object) -> set[type]:
    """Classes of the planner named in an annotation (through unions, tuples, ...)."""
    found: set[type] = set()
    if inspect.isclass(annotation) and annotation.__module__.startswith("planner"):
        found.add(annotation)
    for arg in typing.get_args(annotation):
        found |= _project_types(arg)
    return found


def test_every_type_a_problem_takes_and_a_solution_returns_is_exported() -> None:
    roots = [
        planner.ChainedProblem,
        planner.ArmProblem,
        planner.ChainedSolution,
        planner.ArmSolution,
    ]
    seen: set[type] = set()
    todo = list(roots)
    while todo:
        cls = todo.pop()
        if cls in seen or not dataclasses.is_dataclass(cls):
            continue
        seen.add(cls)
        hints = typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))
        for field in dataclasses.fields(cls):
            todo.extend(_project_types(hints.get(field.name)))
    hidden = sorted(c.__name__ for c in seen if getattr(planner, c.__name__, None) is not c)
    assert not hidden, f"not importable from planner: {hidden}"
