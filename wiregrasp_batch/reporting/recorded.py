"""A run's results.json read back (``replay``), checked before any of it is used.

The file may have been edited, damaged or written by someone else: every field replay uses is
checked as ``docs/schema/results.schema.json`` has it (types, ranges, enums), and more strictly
where the schema cannot say it (numbers finite, hooks within ``loading.MAX_HOOK_M`` of the
origin, parameters of their dataclass field's type and range), so that a bad file ends in one
:class:`~wiregrasp_batch.errors.InputError` naming it and the field, never in a file name, a
path or a simulation made from what it holds. Reads the file (as a regular file, up to
:data:`MAX_RESULTS_BYTES`); writes nothing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

from wiregrasp_batch.errors import InputError, ParamError
from wiregrasp_batch.params import Config, PlanParams, SceneParams, SimParams, TrialParams
from wiregrasp_batch.physics.codes import Verdict
from wiregrasp_batch.planning.loading import MAX_HOOK_M, read_regular_file
from wiregrasp_batch.versions import SCHEMA_VERSION

MAX_RESULTS_BYTES = 4 << 30
"""Largest results.json read, bytes: a run of the most quadruples planned (``--max-quadruples``,
a million) writes about 0.8 GB."""

MAX_GRASP = (1 << 31) - 1
"""Largest grasp number (``replay --grasp``'s range)."""

VERDICTS = tuple(v.name.lower() for v in Verdict)

_PARAMS = {"plan": PlanParams, "scene": SceneParams, "sim": SimParams, "trials": TrialParams}


class _FieldError(Exception):
    """A field that is not what the schema says: ``where`` (a JSON path; None: the whole
    file), ``what``."""

    def __init__(self, where: str | None, what: str):
        super().__init__(what if where is None else f"{where}: {what}")


def _shown(value) -> str:
    """A field's value as the message gives it: short, one line."""
    if isinstance(value, list):
        return f"a list of {len(value)}"
    text = repr(value)
    return text if len(text) <= 48 else text[:45] + "..."


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _get(obj: dict, key: str, where: str):
    if key not in obj:
        raise _FieldError(f"{where}{key}", "missing")
    return obj[key]


def _object(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise _FieldError(where, f"must be an object, got {_shown(value)}")
    return value


def _grasp(value, where: str) -> int:
    if not (isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_GRASP):
        raise _FieldError(where, f"must be a grasp number (an integer from 0 to {MAX_GRASP}), got "
                          f"{_shown(value)}")
    return value


def _finite(value, where: str, null: bool = False):
    if value is None and null:
        return value
    if not (_number(value) and math.isfinite(value)):
        raise _FieldError(where, f"must be a finite number{' or null' if null else ''}, got "
                          f"{_shown(value)}")
    return value


def _index(value, where: str, null: bool = False):
    if value is None and null:
        return value
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
        raise _FieldError(where, f"must be an integer of 0 or more"
                                 f"{' or null' if null else ''}, got {_shown(value)}")
    return value


def _hooks(value, where: str) -> None:
    if not (isinstance(value, list) and len(value) == 4):
        raise _FieldError(where, f"must be a list of four hooks, got {_shown(value)}")
    for h, hook in enumerate(value):
        at = f"{where}[{h}]"
        hook = _object(hook, at)
        for key in ("x_m", "y_m", "yaw_rad"):
            v = _finite(_get(hook, key, f"{at}."), f"{at}.{key}")
            if key != "yaw_rad" and abs(v) > MAX_HOOK_M:
                raise _FieldError(f"{at}.{key}", f"{v:g} m from the part frame's origin, "
                                                 f"beyond the {MAX_HOOK_M:g} m of any hook")


def _combination(c, where: str) -> None:
    c = _object(c, where)
    _grasp(_get(c, "grasp", f"{where}."), f"{where}.grasp")
    _hooks(_get(c, "hooks", f"{where}."), f"{where}.hooks")
    verdict = _get(c, "verdict", f"{where}.")
    if verdict not in VERDICTS:
        raise _FieldError(f"{where}.verdict", f"must be one of {', '.join(VERDICTS)}, got "
                                       f"{_shown(verdict)}")
    for key in ("t_fail_s", "t_decided_s"):
        if key in c:
            _finite(c[key], f"{where}.{key}", null=True)


def _param_type(value, annotation: str) -> bool:
    """Whether a parameter's value has its field's type (``annotation``: 'float', 'int | None'
    ...): a float field takes an integer too, no field a bool where it wants a number."""
    kinds = [k.strip() for k in annotation.split("|")]
    if value is None:
        return "None" in kinds
    if isinstance(value, bool):
        return "bool" in kinds
    return any((k == "int" and isinstance(value, int)) or (k == "float" and _number(value))
               or (k == "str" and isinstance(value, str)) for k in kinds)


def config_of(doc: dict) -> Config:
    """The Config that results.json ``doc`` records in ``params`` (fields it lacks: their
    defaults; fields this version does not know: ignored), each value checked for its field's
    type and range.

    Raises
    ------
    _FieldError
        A section that is no object, a value of another type, or out of its range.
    """
    params = _object(doc.get("params") or {}, "params")
    sections = {}
    for name, cls in _PARAMS.items():
        given = _object(params.get(name) or {}, f"params.{name}")
        values = {}
        for f in dataclasses.fields(cls):
            if f.name not in given:
                continue
            v = given[f.name]
            kind = str(f.type)
            if not _param_type(v, kind) or (isinstance(v, float) and not math.isfinite(v)):
                want = {"float": "a number", "int": "an integer", "bool": "true or false",
                        "str": "text"}[kind.split("|")[0].strip()]
                raise _FieldError(f"params.{name}.{f.name}", f"must be {want}, got {_shown(v)}")
            values[f.name] = v
        sections[name] = values
    try:
        return Config(**{name: cls(**sections[name]) for name, cls in _PARAMS.items()})
    except (ParamError, TypeError, ValueError) as e:
        raise _FieldError("params", str(e)) from None


def check_results(doc) -> Config:
    """Check the fields of results.json ``doc`` that replay uses (see the module's docstring);
    returns its Config (:func:`config_of`).

    Raises
    ------
    _FieldError
        The first field that is not what the schema says (a JSON path and what is wrong).
    """
    if not isinstance(doc, dict):
        kind = {list: "a list", str: "text", type(None): "null"}.get(type(doc), "a number")
        raise _FieldError(None, f"not a results file of wiregrasp_batch: a JSON object "
                                f"expected, got {kind}")
    version = doc.get("schema_version")
    if not (isinstance(version, int) and not isinstance(version, bool)
            and 1 <= version <= SCHEMA_VERSION):
        raise _FieldError("schema_version", f"must be a layout this version reads (1 to "
                                     f"{SCHEMA_VERSION}), got {_shown(version)}")
    part = _get(doc, "part", "")
    if not (isinstance(part, str) and part and "\0" not in part):
        raise _FieldError("part", f"must be the STL file's name, got {_shown(part)}")
    body = doc.get("body")
    if body is not None:
        body = _object(body, "body")
        _index(_get(body, "index", "body."), "body.index")
        _index(body.get("copy_of"), "body.copy_of", null=True)
    best = doc.get("best")
    if best is not None:
        _grasp(_get(_object(best, "best"), "grasp", "best."), "best.grasp")
    combos = _get(doc, "combinations", "")
    if not isinstance(combos, list):
        raise _FieldError("combinations", f"must be a list, got {_shown(combos)}")
    for k, c in enumerate(combos):
        _combination(c, f"combinations[{k}]")
    return config_of(doc)


def read_results(run_dir: str):
    """results.json of the run folder ``run_dir``, checked (:func:`check_results`), and its
    Config (:func:`config_of`).

    Raises
    ------
    InputError
        The file is no regular file, too large, not JSON, or a field is not what the schema
        says; the message names the field.
    """
    path = os.path.join(run_dir, "results.json")
    data = read_regular_file(path, MAX_RESULTS_BYTES, what="results file")
    try:
        doc = json.loads(data)
    except RecursionError:
        raise InputError(path, "not valid JSON (nested too deeply)") from None
    except ValueError as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    try:
        return doc, check_results(doc)
    except _FieldError as e:
        raise InputError(path, str(e)) from None
