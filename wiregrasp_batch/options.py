"""The parameter dataclasses' command-line options: one per field, generated from its metadata
(``params.option``), and the parsed options read back into the dataclasses. ``cli`` builds the
parser with them, ``commands`` makes a command's Config with them."""

from __future__ import annotations

import dataclasses

from wiregrasp_batch.params import Config, PlanParams, SceneParams, SimParams, TrialParams, flag_of

_TYPES = {"int": int, "float": float, "str": str, "bool": bool}


def add_param_options(parser, cls, title: str, given_grasps: bool = False) -> None:
    """Add one option per field of the parameter dataclass ``cls`` (flag, type, choices, help
    and default from the field and its :func:`params.option` metadata). ``given_grasps``: only
    the fields that ``validate`` (given placements, no planning) uses."""
    g = parser.add_argument_group(title)
    for f in dataclasses.fields(cls):
        md = f.metadata
        if given_grasps and not md.get("validate", True):
            continue
        kind = _TYPES[str(f.type).split("|")[0].strip()]
        help_text = md["help"]
        if kind is bool:
            action = "store_false" if f.default else "store_true"
            g.add_argument(flag_of(cls, f.name), dest=f.name, action=action, help=help_text)
            continue
        default = f.default
        if given_grasps and md.get("from_grasps"):  # None: not given (params_from_args)
            help_text += f" (default: the grasp file's placement, else {f.default})"
            default = None
        elif f.default is not None:
            help_text += f" (default: {f.default})"
        flag = flag_of(cls, f.name)
        g.add_argument(flag, dest=f.name, type=kind, default=default, choices=md.get("choices"),
                       metavar=None if md.get("choices") else flag[2:].upper().replace("-", "_"),
                       help=help_text)


def params_from_args(cls, a):
    """An instance of ``cls`` from the parsed options (fields without an option, and options
    not given that take their value from elsewhere (None): defaults)."""
    return cls(**{f.name: getattr(a, f.name) for f in dataclasses.fields(cls)
                  if hasattr(a, f.name) and not (getattr(a, f.name) is None
                                                 and f.metadata.get("from_grasps"))})


def config_from_args(a) -> Config:
    """The Config of parsed ``plan``/``run``/``validate``/``sweep`` options."""
    return Config(plan=params_from_args(PlanParams, a), scene=params_from_args(SceneParams, a),
                  sim=params_from_args(SimParams, a), trials=params_from_args(TrialParams, a))
