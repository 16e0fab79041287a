"""The parameter dataclasses (``params.py``): each field's range, declared once in its
metadata, is what the class accepts, and the class's docstring says it. (The command-line
options made from the fields: ``test_cli.py``.)"""

import dataclasses

import pytest

from wiregrasp_batch.errors import ParamError
from wiregrasp_batch.params import Bound, PlanParams, SceneParams, SimParams, TrialParams, flag_of

PARAMS = (PlanParams, SceneParams, SimParams, TrialParams)


def _bound(b, params):
    return b(params) if isinstance(b, Bound) else b


def _past(value, kind: str, direction: int):
    """The nearest value beyond a bound: one more (less) for an int, a millionth of its size
    (at least 1e-6) for a float."""
    if kind == "int":
        return value + direction
    return value + direction * max(abs(value) * 1e-6, 1e-6)


def _error(cls, **kw):
    try:
        cls(**kw)
    except ParamError as e:
        return str(e)
    return None


@pytest.mark.parametrize("cls", PARAMS)
def test_each_field_takes_its_declared_range_and_refuses_past_it(cls):
    """At each end of a field's range (the other fields at their defaults) its range check
    passes; just past either end the class refuses the value, naming the option and the
    range."""
    ranged = [f for f in dataclasses.fields(cls) if f.metadata["lo"] is not None]
    assert ranged
    for f in ranged:
        kind = str(f.type).split("|")[0].strip()
        lo, hi = (_bound(f.metadata[b], cls()) for b in ("lo", "hi"))
        flag = flag_of(cls, f.name)
        for end in (lo, hi):  # a relation, or another field's range, may refuse it; not its own
            said = _error(cls, **{f.name: end})
            assert said is None or not said.startswith(f"{flag} must be between"), (flag, said)
        for value in (_past(lo, kind, -1), _past(hi, kind, +1)):
            assert _error(cls, **{f.name: value}) == (
                f"{flag} must be between {lo} and {hi}, got {value}"), (flag, value)


@pytest.mark.parametrize("cls", PARAMS)
def test_every_field_is_in_the_docstring_with_its_option_range_and_default(cls):
    """The Attributes of each class's docstring list every field, in order, each with its
    help, its option, its range or choices and its default, all from the field's metadata."""
    doc = " ".join(cls.__doc__.split())
    at = 0
    for f in dataclasses.fields(cls):
        md = f.metadata
        entry = doc.index(f" {f.name} : ", at)
        assert entry > at, f.name
        at = entry
        end = doc.find(" : ", entry + len(f.name) + 4)
        text = doc[entry:end if end > 0 else None]
        first = " ".join(md["help"].replace("%%", "%").split())
        assert first[0].upper() + first[1:] in text, f.name
        assert f"``{md['invert'] or flag_of(cls, f.name)}``" in text, f.name
        assert f"default {f.default!r}" in text, f.name
        if md["choices"]:
            assert "one of " + ", ".join(repr(c) for c in md["choices"]) in text, f.name
        elif md["lo"] is not None:
            lo, hi = (md[b].text if isinstance(md[b], Bound) else repr(md[b])
                      for b in ("lo", "hi"))
            assert f"{lo} to {hi}" in text, f.name


def test_every_numeric_field_has_a_range_or_choices():
    """A number a user gives is always checked: every int or float field declares its range
    (bar the one whose range is open at 0, checked with the others it relates to)."""
    unchecked = [f"{cls.__name__}.{f.name}" for cls in PARAMS for f in dataclasses.fields(cls)
                 if str(f.type).split("|")[0].strip() in ("int", "float")
                 and f.metadata["lo"] is None and not f.metadata["choices"]]
    assert unchecked == ["PlanParams.distance_factor"]
    assert _error(PlanParams, distance_factor=0.0) == "--distance-factor must be in (0, 1], got 0.0"
    assert _error(PlanParams, distance_factor=1.0) is None
