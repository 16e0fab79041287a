"""The Warp kernels' discipline, read from their source (``ast``; nothing is launched): the
mujoco_warp rule that an ``_in`` is never written and an ``_out`` never read (but by an atomic
update or by passing it on as an ``_out``), parameters in the order Model and params, ``_in``,
``_out``, every launch listing its inputs and outputs as the kernel takes them, and every index
into the per-world state naming a field of the kind it indexes."""

from __future__ import annotations

import ast
import inspect
import os
import textwrap

import pytest

wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from wiregrasp_batch.physics import drive_warp, state  # noqa: E402
from wiregrasp_batch.physics import lift_kernels as kernels  # noqa: E402

MODULES = {"kernels": kernels, "drive_warp": drive_warp}
ATOMICS = {"atomic_add", "atomic_max", "atomic_min", "atomic_sub"}


def _functions():
    """name -> (module alias, python function, is a kernel) of every kernel and wp.func of the
    lift's modules (the row-copying kernels of ``RESET_ROWS`` too)."""
    out = {}
    for alias, mod in MODULES.items():
        for name, obj in vars(mod).items():
            if isinstance(obj, wp.Kernel) or type(obj).__name__ == "Function" and hasattr(
                    obj, "func") and getattr(obj.func, "__module__", None) == mod.__name__:
                out[name] = (alias, obj.func, isinstance(obj, wp.Kernel))
    for dtype, k in kernels.RESET_ROWS.items():
        out[f"RESET_ROWS[{dtype.__name__}]"] = ("kernels", k.func, True)
    return out


FUNCTIONS = _functions()


def _tree(func) -> ast.FunctionDef:
    return ast.parse(textwrap.dedent(inspect.getsource(func))).body[0]


def _root(node):
    """The name an expression (``a.b[i].c``) is rooted at, or None."""
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _params(func) -> list:
    return list(inspect.signature(func).parameters)


def _callee(call) -> str | None:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def _holds_memory(annotation) -> bool:
    """Whether a parameter of this type refers to device memory (an array, or a struct with an
    array in it): a struct of values is the callee's own copy."""
    if isinstance(annotation, str):  # a postponed annotation (this file's own examples)
        return "array" in annotation
    members = getattr(annotation, "vars", None)
    if members is None:
        return isinstance(annotation, wp.array)
    return any(_holds_memory(v.type) for v in members.values())


def violations(name: str, func) -> list:
    """What in ``func`` breaks the ``_in`` / ``_out`` rule, as lines of text."""
    tree = _tree(func)
    sig = inspect.signature(func).parameters
    params = list(sig)
    outs = {p for p in params if p.endswith("_out")}
    read_only = {p for p in params if p not in outs and _holds_memory(sig[p].annotation)}
    bad, allowed = [], set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AugAssign)):
            _assigned(name, node, outs, read_only, bad, allowed)
        elif isinstance(node, ast.Call) and _callee(node) in ATOMICS:
            r = _root(node.args[0])
            if r in read_only:
                bad.append(f"{name}: atomically updates {r}")
            if r in outs:
                allowed.add(id(_name_node(node.args[0])))
        elif isinstance(node, ast.Call) and _callee(node) in FUNCTIONS:
            _passed(name, node, outs, read_only, bad, allowed)
    return bad + [f"{name}: reads {node.id} at line {node.lineno}" for node in ast.walk(tree)
                  if isinstance(node, ast.Name) and node.id in outs
                  and isinstance(node.ctx, ast.Load) and id(node) not in allowed]


def _assigned(name, node, outs, read_only, bad: list, allowed: set) -> None:
    """An assignment's breaks of the rule (a write to an ``_in``) into ``bad``, and the
    ``_out`` names it writes (not reads) into ``allowed``."""
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    for t in targets:
        for leaf in (t.elts if isinstance(t, ast.Tuple) else [t]):
            r = _root(leaf)
            if r in read_only and not isinstance(leaf, ast.Name):
                bad.append(f"{name}: writes {r}")
            if r in outs:
                allowed.add(id(_name_node(leaf)))


def _passed(name, node, outs, read_only, bad: list, allowed: set) -> None:
    """A call of one of the kernels' functions: an ``_out`` passed on as anything but an
    ``_out``, or an ``_in`` passed on as an ``_out``, into ``bad``."""
    callee = _params(FUNCTIONS[_callee(node)][1])
    for arg, p in zip(node.args, callee, strict=False):
        r = _root(arg)
        if r in outs and p.endswith("_out"):
            allowed.add(id(_name_node(arg)))
        elif r in outs:
            bad.append(f"{name}: passes {r} on as {p}")
        elif r in read_only and p.endswith("_out"):
            bad.append(f"{name}: passes {r} on as {p}, which is written")


def _name_node(expr):
    while isinstance(expr, (ast.Attribute, ast.Subscript)):
        expr = expr.value
    return expr


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_an_in_is_never_written_and_an_out_never_read(name):
    _, func, _ = FUNCTIONS[name]
    assert violations(name, func) == []


def test_the_check_sees_a_write_to_an_in_and_a_read_of_an_out():
    def kernel(n: int, a_in: wp.array(dtype=float), b_out: wp.array(dtype=float)):
        i = wp.tid()
        a_in[i] = b_out[i] + float(n)
        wp.atomic_add(a_in, 0, 1.0)

    got = violations("kernel", kernel)
    assert "kernel: writes a_in" in got and "kernel: atomically updates a_in" in got
    assert any(g.startswith("kernel: reads b_out") for g in got)


def _kernels():
    return {n: f for n, (_, f, is_kernel) in FUNCTIONS.items() if is_kernel}


@pytest.mark.parametrize("name", sorted(_kernels()))
def test_kernel_parameters_come_model_first_then_in_then_out(name):
    """Model and params (no suffix), then what is read, then what is written: so that a launch
    gives ``inputs`` and ``outputs`` in the kernel's order."""
    rank = [2 if p.endswith("_out") else 1 if p.endswith("_in") else 0
            for p in _params(_kernels()[name])]
    assert rank == sorted(rank), _params(_kernels()[name])


def _launches():
    """(line, kernel name, number of inputs, number of outputs) of every ``wp.launch`` of the
    Warp pool (``warp_batch.py``) of a kernel of the lift's modules."""
    path = os.path.join(os.path.dirname(kernels.__file__), "warp_batch.py")
    with open(path) as f:
        tree = ast.parse(f.read())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and _callee(node) == "launch" and node.args:
            k = node.args[0]
            if isinstance(k, ast.Attribute) and isinstance(k.value, ast.Name) \
                    and k.value.id in MODULES:
                kw = {a.arg: a.value for a in node.keywords}
                out.append((node.lineno, k.attr, len(kw["inputs"].elts),
                            len(kw["outputs"].elts)))
    return out


def test_every_launch_lists_the_kernels_inputs_and_outputs():
    launches = _launches()
    assert {name for _, name, _, _ in launches} == {
        "hook_drive", "park_failed", "max_penetration", "part_loads", "judge_step", "collect",
        "reset"}
    for line, name, n_in, n_out in launches:
        params = _params(FUNCTIONS[name][1])
        outs = sum(p.endswith("_out") for p in params)
        assert (n_in, n_out) == (len(params) - outs, outs), (line, name)


def test_every_row_of_the_world_state_is_indexed_in_its_kind():
    """``world.floats[Row.max_slip, i]``: the row of a float field in the floats, and so on
    for every kind, wherever the kernels index the per-world state by name."""
    member_of = {f.name: kernels.MEMBERS[f.kind] for f in state.FIELDS}
    seen = set()
    for name, (_, func, _) in FUNCTIONS.items():
        for node in ast.walk(_tree(func)):
            pairs = []
            if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Tuple):
                pairs.append((node.value, node.slice.elts[0]))
            if isinstance(node, ast.Call) and _callee(node) in ATOMICS and len(node.args) > 1:
                pairs.append((node.args[0], node.args[1]))
            for array, row in pairs:
                if isinstance(row, ast.Attribute) and isinstance(row.value, ast.Name) \
                        and row.value.id == "Row":
                    assert isinstance(array, ast.Attribute), (name, row.attr)
                    assert array.attr == member_of[row.attr], (name, row.attr, array.attr)
                    seen.add(row.attr)
    assert len(seen) >= 20  # the rules use most of the table's fields by name
