"""The command line: each command's outputs on small parts, the options generated from the
parameter dataclasses (one per field, defaults shown, errors naming real options), and what
``pip install .`` must carry for the commands to work (every subpackage, the bench's part)."""

import argparse
import dataclasses
import json
import os
import re
import subprocess
import sys

import pytest
import shapes
from helpers import SHORT_ARGS, assert_error_line, known_placements, run_cli, write_box

from wiregrasp_batch.bench import default_part as default_bench_part
from wiregrasp_batch.cli import build_parser
from wiregrasp_batch.errors import ParamError
from wiregrasp_batch.options import config_from_args
from wiregrasp_batch.params import (
    Config,
    PlanParams,
    SceneParams,
    SimParams,
    TrialParams,
    flag_of,
)

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
PARAMS = (PlanParams, SceneParams, SimParams, TrialParams)

# ---- plan, run, validate on small parts ----


def test_plan_json_and_figure(tmp_path, capsys):
    path = shapes.write_ascii_stl(tmp_path / "l.stl", shapes.l_shape())
    code, out, _ = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"), "--units", "mm",
                           "--export-grasp", "0")
    assert code == 0
    doc = json.load(open(tmp_path / "o" / "plan.json"))
    for key in ("part", "sha256", "units", "scale_to_m", "offset_m", "centroid_m", "params",
                "candidates", "quadruples", "timings_s"):
        assert key in doc
    assert doc["units"] == "mm" and doc["scale_to_m"] == 1e-3
    assert abs(doc["offset_m"] - 1.5e-3) < 1e-12
    assert len(doc["candidates"]) == 81
    c = doc["candidates"][0]
    assert set(c) == {"x_m", "y_m", "kind", "dir", "turn_deg"}
    # Part frame, not re-centred: the L spans 0..40 mm.
    xs = [c["x_m"] for c in doc["candidates"]]
    assert min(xs) == pytest.approx(-1.5e-3, abs=1e-4) and max(xs) == pytest.approx(41.5e-3,
                                                                                  abs=1e-4)
    assert doc["params"]["plan"]["n_target"] == 80
    assert all(len(q) == 4 for q in doc["quadruples"]) and doc["quadruples"]
    for f in ("candidates.png", "grasp_0_bed.glb", "grasp_0_bed.stl"):
        assert os.path.getsize(tmp_path / "o" / f) > 1000
    # The exported hooks have the simulated geometry: tip axis 0.5 mm + 0.4 mm under the part,
    # tips reaching offset + 3 mm = 4.5 mm from the wire axis.
    import trimesh

    from wiregrasp_batch.planning.hooks import hook_geometry

    g = hook_geometry(PlanParams(), SceneParams(), 0.0)
    assert g.tip_z_m == pytest.approx(-0.9e-3) and g.tip_length_m == pytest.approx(4.5e-3)
    merged = trimesh.load(tmp_path / "o" / "grasp_0_bed.stl")
    assert merged.bounds[0, 2] == pytest.approx(g.tip_z_m - g.wire_radius_m, abs=1e-5)


def test_export_grasp_out_of_range(tmp_path, capsys):
    path = shapes.write_binary_stl(tmp_path / "sq.stl", shapes.square())
    code, _, err = run_cli(capsys, "plan", path, "--out", str(tmp_path / "o"),
                           "--export-grasp", "999999")
    said = assert_error_line(code, err, path)
    m = re.fullmatch(r"--export-grasp 999999: the plan has (\d+) quadruples \(valid: 0\.\.(\d+)\)",
                     said)
    assert m and int(m[2]) == int(m[1]) - 1, said
    assert not (tmp_path / "o" / "plan.json").exists()


def test_validate_command_with_grasps_json(tmp_path, capsys):
    pytest.importorskip("mujoco")
    stl = write_box(tmp_path)
    xy, d = known_placements()
    grasps = [[{"x_m": float(xy[k, h, 0]), "y_m": float(xy[k, h, 1]),
                "dir": [float(d[k, h, 0]), float(d[k, h, 1])]} for h in range(4)]
              for k in range(3)]
    gj = tmp_path / "grasps.json"
    gj.write_text(json.dumps(grasps))
    out = tmp_path / "out"
    code, printed, _ = run_cli(capsys, "validate", stl, "--grasps", gj, "--out", out,
                               "--backend", "mujoco", *SHORT_ARGS, "--cache-dir", tmp_path / "c")
    assert code == 0
    doc = json.load(open(out / "results.json"))
    verdicts = [c["verdict"] for c in doc["combinations"]]
    assert verdicts[0] == "success" and verdicts[1] != "success" and verdicts[2] == "fall"
    s = doc["summary"]
    assert s["n_combinations"] == 3 and s["n_success"] == 1 and s["backend"] == "mujoco"
    assert (out / "scene.xml").exists() and (out / "combinations.csv").exists()
    import mujoco

    mujoco.MjModel.from_xml_path(str(out / "scene.xml"))  # the exported scene opens
    assert re.search(r"^  number of success combinations +1( \(\d+ proven steady before the "
                     r"lift.s end\))?$", printed, re.M), printed
    assert list((tmp_path / "c" / "coacd").glob("*.npz"))  # --cache-dir is where it decomposed


def test_bad_grasps_json_is_one_line(tmp_path, capsys):
    stl = write_box(tmp_path)
    gj = tmp_path / "g.json"
    gj.write_text('[[{"x_m": 0}]]')
    code, _, err = run_cli(capsys, "validate", stl, "--grasps", gj, "--out", tmp_path / "o")
    assert_error_line(code, err, gj, "grasp 0: must be a list of four hooks")


def test_lift_too_short_to_judge_is_rejected(tmp_path, capsys):
    stl = write_box(tmp_path)
    code, _, err = run_cli(capsys, "run", stl, "--out", tmp_path / "o", "--lift-s", "0.12",
                           "--backend", "mujoco")
    assert_error_line(code, err, stl, "--lift-s the hooks rise only 2 mm; at least 11 mm "
                                      "(twice fall threshold + tip gap) is needed to judge a grasp")


def test_run_command_on_a_box_reports_the_subset(tmp_path, capsys):
    """`run` end to end (default backend, short lift): plans a box, validates a seeded subset,
    writes results whose summary says how many of the valid quadruples were validated. The
    default backend is CUDA where there is a GPU, else MuJoCo C on all cores."""
    pytest.importorskip("mujoco")
    stl = write_box(tmp_path)
    out = tmp_path / "o"
    code, printed, _ = run_cli(capsys, "run", stl, "--out", out, *SHORT_ARGS,
                               "--max-combinations", "3")
    assert code == 0
    s = json.loads((out / "results.json").read_text())["summary"]
    n_planned = len(json.loads((out / "plan.json").read_text())["quadruples"])
    assert s["n_combinations"] == 3 and s["n_valid_combinations"] == n_planned > 3
    assert f"{s['n_valid_combinations']} (3 validated" in printed
    assert s["n_success"] + s["n_fall"] + s["n_tilt"] + s["n_unstable"] == 3
    # auto: MuJoCo C without a GPU, and with one for a batch this small (--cpu-tail-worlds)
    assert s["backend"] == "mujoco"


def test_bench_help_in_a_process():
    """``python -m wiregrasp_batch bench --help`` works and names its options and its default
    part."""
    r = subprocess.run([sys.executable, "-m", "wiregrasp_batch", "bench", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == ""
    for option in ("--parts", "--sizes", "--nstep", "--mujoco-nstep", "--lift-s",
                   "--e2e-combinations", "--backend", "--out"):
        assert option in r.stdout
    assert "default: angle_block, shipped with the package" in " ".join(r.stdout.split())


HEAVY = ("trimesh", "scipy", "cv2", "mujoco", "warp", "mujoco_warp", "coacd", "ray", "tqdm",
         "wiregrasp_batch.commands", "wiregrasp_batch.pipeline", "wiregrasp_batch.planning")


def test_help_and_the_package_load_no_heavy_module():
    """``import wiregrasp_batch`` imports none of its modules (its names load on first use),
    and ``--help`` only the parser's: neither loads the geometry, the physics nor the
    commands."""
    code = ("import sys\n"
            "import wiregrasp_batch\n"
            "bare = sorted(m for m in sys.modules if m.startswith('wiregrasp_batch.'))\n"
            "from wiregrasp_batch.cli import main\n"
            "try:\n"
            "    main(['run', '--help'])\n"
            "except SystemExit:\n"
            "    pass\n"
            f"heavy = sorted(m for m in {HEAVY!r} if m in sys.modules)\n"
            "print(bare, heavy, wiregrasp_batch.Config.__name__, file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": ROOT})
    assert r.returncode == 0 and "usage: wiregrasp_batch run" in r.stdout, r.stderr
    assert r.stderr.strip() == "[] [] Config"


def test_commands_that_run_no_warp_load_none_of_it():
    """The commands (their module imports every command's code) and the MuJoCo C backend load
    neither warp nor mujoco_warp (a few seconds a process): only a Warp lift or `bench` does."""
    code = ("import sys\n"
            "import wiregrasp_batch.commands, wiregrasp_batch.physics.mujoco_c\n"
            "print(sorted(m for m in ('warp', 'mujoco_warp', 'ray') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": ROOT})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


# ---- the options generated from the parameter dataclasses ----


def _command(name):
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _options(name):
    """Option string -> argparse action of command ``name``."""
    return {s: a for a in _command(name)._actions for s in a.option_strings}


def _offered(command, cls):
    """The fields of ``cls`` that ``command`` has an option for."""
    if command == "plan" and cls is not PlanParams:
        return []
    fields = dataclasses.fields(cls)
    if command == "validate" and cls in (PlanParams, TrialParams):  # given placements
        return [f for f in fields if f.metadata["validate"]]
    return list(fields)


def _kind(f):
    return str(f.type).split("|")[0].strip()


COMMANDS = ("plan", "run", "validate", "sweep")


@pytest.mark.parametrize("cls", PARAMS)
def test_every_parameter_is_an_option_of_run_with_its_default_in_the_help(cls):
    options = _options("run")
    text = " ".join(_command("run").format_help().split())
    for f in dataclasses.fields(cls):
        flag = flag_of(cls, f.name)
        assert flag in options, flag
        action = options[flag]
        assert action.dest == f.name
        help_text = " ".join(action.help.replace("%%", "%").split())
        assert help_text in text, flag  # rendered in run --help
        if _kind(f) == "bool":  # a flag: giving it sets the other value
            assert action.default is f.default and action.const is (not f.default), flag
        elif f.default is None:  # the help says in words what None does
            assert action.default is None and "(default: " in help_text, flag
        else:
            assert action.default == f.default and f"(default: {f.default})" in help_text, flag


@pytest.mark.parametrize("command", COMMANDS)
def test_no_option_gives_the_dataclass_defaults(command):
    if command == "validate":
        argv = ["validate", "p.stl", "--grasps", "g.json", "--out", "o"]
    elif command == "sweep":
        argv = ["sweep", "parts/", "--out", "o"]
    else:
        argv = [command, "p.stl", "--out", "o"]
    a = build_parser().parse_args(argv)
    assert config_from_args(a) == Config()
    for cls in PARAMS:
        assert {f.name for f in _offered(command, cls)} <= set(vars(a)), cls.__name__


def _valid_other_value(cls, f):
    """A value of field ``f`` other than its default that every range check accepts: twice
    the default, or half of it where twice is out of range (a probability such as
    --robust-p-lower)."""
    if f.metadata["choices"]:
        return next(c for c in f.metadata["choices"] if c != f.default)
    if f.default is None:
        return 1
    if not f.default:
        return 1
    twice = f.default * 2
    try:
        cls(**{f.name: twice})
    except ParamError:
        assert isinstance(f.default, float) and f.default <= 1, f.name  # bounded by 1 only
        return f.default / 2
    return twice


@pytest.mark.parametrize("command", COMMANDS)
def test_each_option_sets_its_own_field_only(command):
    base = ["parts/", "--out", "o"] if command == "sweep" else ["p.stl", "--out", "o"]
    if command == "validate":
        base += ["--grasps", "g.json"]
    for cls in PARAMS:
        section = {PlanParams: "plan", SceneParams: "scene", SimParams: "sim",
                   TrialParams: "trials"}[cls]
        for f in _offered(command, cls):
            flag = flag_of(cls, f.name)
            if _kind(f) == "bool":
                args, want = [flag], not f.default
            else:
                want = _valid_other_value(cls, f)
                args = [flag, str(want)]
            config = config_from_args(build_parser().parse_args([command, *base, *args]))
            params = getattr(config, section)
            assert getattr(params, f.name) == want, flag
            assert params == dataclasses.replace(cls(), **{f.name: want}), flag
            others = {"plan", "scene", "sim", "trials"} - {section}
            assert all(getattr(config, s) == getattr(Config(), s) for s in others), flag


def _out_of_range(cls, f):
    """(value, ParamError message) for each absurd value of field ``f`` that ``cls`` refuses
    (a choice it does not have; a huge negative and a huge positive number)."""
    if f.metadata["choices"]:
        bad = ["bogus"]
    elif _kind(f) == "int":
        bad = [-10 ** 12, 10 ** 12]
    else:
        bad = [-1e12, 1e12]
    said = []
    for value in bad:
        try:
            cls(**{f.name: value})
        except ParamError as e:
            said.append((value, str(e)))
    return said


@pytest.mark.parametrize("cls", PARAMS)
def test_every_numeric_parameter_rejects_absurd_values_naming_its_own_option(cls):
    """An absurd value of any field is refused by the dataclass with an error that starts with
    that field's option; every option the message names exists on ``run``."""
    options = _options("run")
    for f in dataclasses.fields(cls):
        if _kind(f) == "bool":
            continue
        said = _out_of_range(cls, f)
        assert said, f.name
        for _, message in said:
            assert message.startswith(flag_of(cls, f.name) + " "), message
            assert set(re.findall(r"--[a-z][a-z0-9-]*", message)) <= set(options), message


@pytest.mark.parametrize("command", COMMANDS)
def test_parameter_errors_on_the_command_line_are_one_line_naming_an_option_it_has(
        tmp_path, capsys, command):
    """Every offered field, given absurdly on ``command``: exit 2 and the one line
    ``error: <part (sweep: --out)>: <the dataclass's message>``, and every option it names is
    one of the command's; nothing is written. Cross-field checks too."""
    stl = write_box(tmp_path)
    out = tmp_path / "o"
    head = [command, tmp_path if command == "sweep" else stl, "--out", out]
    if command == "validate":
        head += ["--grasps", tmp_path / "g.json"]
    where = out if command == "sweep" else stl
    options = _options(command)
    cases = []
    for cls in PARAMS:
        for f in _offered(command, cls):
            if _kind(f) == "bool" or f.metadata["choices"]:
                continue  # a flag has no range; argparse refuses a choice it does not know
            cases += [([flag_of(cls, f.name), str(v)], m) for v, m in _out_of_range(cls, f)]
    cross = [(["--n-target", "20", "--min-interval", "6"], PlanParams(n_target=20),
              "min_interval", 6),
             (["--lift-s", "4", "--settle-s", "5"], SimParams(lift_s=4), "settle_s", 5),
             (["--timestep-s", "0.002"], SimParams(), "timestep_s", 0.002)]  # > contact's 1/2
    for args, base, name, value in cross:
        if not all(a in options for a in args if a.startswith("--")):
            continue  # not offered on this command
        with pytest.raises(ParamError) as e:
            dataclasses.replace(base, **{name: value})
        cases.append((args, str(e.value)))
    assert len(cases) > 10
    for args, message in cases:
        code, _, err = run_cli(capsys, *head, *args)
        assert_error_line(code, err, where, message)
        assert set(re.findall(r"--[a-z][a-z0-9-]*", message)) <= set(options), message
    assert not out.exists()


@pytest.mark.parametrize("command", COMMANDS)
def test_a_choice_it_does_not_know_is_a_usage_error_naming_the_option(tmp_path, capsys,
                                                                      command):
    head = [command, "parts/" if command == "sweep" else "p.stl", "--out", tmp_path / "o"]
    if command == "validate":
        head += ["--grasps", "g.json"]
    for cls in PARAMS:
        for f in _offered(command, cls):
            if f.metadata["choices"]:
                flag = flag_of(cls, f.name)
                code, _, err = run_cli(capsys, *head, flag, "bogus")
                choices = ", ".join(repr(c) for c in f.metadata["choices"])
                assert_error_line(code, err, f"wiregrasp_batch {command}",
                                  f"argument {flag}: invalid choice: 'bogus' (choose from "
                                  f"{choices})")


def test_options_named_in_the_package_exist():
    """Every ``--option`` the package's messages, help texts and docstrings name is an option
    of the command line (the MuJoCo viewer's ``--mjcf`` apart)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    known = {s for p in (parser, *sub.choices.values()) for a in p._actions
             for s in a.option_strings}
    missing = []
    for folder, _, files in os.walk(os.path.join(ROOT, "wiregrasp_batch")):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                for n, line in enumerate(open(path).read().splitlines(), 1):
                    for option in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", line):
                        if option not in known | {"--mjcf"}:
                            missing.append(f"{os.path.relpath(path, ROOT)}:{n}: {option}")
    assert not missing


# ---- what an install must carry ----


def _pyproject():
    """pyproject.toml's [tool.setuptools] (read with tomllib, or tomli before Python 3.11: a
    test dependency there)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        return tomllib.load(f)["tool"]["setuptools"]


def _installed_packages() -> set:
    """The packages ``pip install .`` installs: pyproject.toml's [tool.setuptools] packages."""
    return set(_pyproject()["packages"])


def _package_folder(package: str) -> str:
    """Where ``package`` comes from: its package-dir mapping, or its own folder."""
    mapped = _pyproject().get("package-dir", {}).get(package)
    return os.path.join(ROOT, mapped) if mapped else os.path.join(ROOT, *package.split("."))


def test_every_subpackage_is_installed():
    """``pip install .`` installs each folder of wiregrasp_batch/ with Python modules (its
    kernels included), each with its __init__.py, and scenes/ as wiregrasp_batch.scenes: the
    list in pyproject.toml is what setuptools' discovery finds there, no folder forgotten."""
    import setuptools

    found = set()
    for folder, dirs, files in os.walk(os.path.join(ROOT, "wiregrasp_batch")):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        if any(n.endswith(".py") for n in files):
            rel = os.path.relpath(folder, ROOT)
            assert "__init__.py" in files, f"{rel} has modules but no __init__.py"
            found.add(rel.replace(os.sep, "."))
    assert "wiregrasp_batch.sweep" in found
    discovered = set(setuptools.find_packages(ROOT, include=["wiregrasp_batch",
                                                             "wiregrasp_batch.*"]))
    assert discovered == found
    assert _installed_packages() == found | {"wiregrasp_batch.scenes"}
    assert os.path.isfile(os.path.join(_package_folder("wiregrasp_batch.scenes"), "__init__.py"))


def test_bench_default_part_is_shipped_package_data():
    """``bench`` without ``--parts`` measures angle_block: bench.default_part() is an
    existing file, the example's bytes, inside the package data pyproject.toml installs."""
    import fnmatch

    path = default_bench_part()
    assert os.path.isfile(path)
    with open(path, "rb") as f, open(os.path.join(ROOT, "examples", "angle_block.stl"), "rb") as g:
        assert f.read() == g.read()
    st = _pyproject()
    package = "wiregrasp_batch.scenes"
    assert package in _installed_packages()
    folder = _package_folder(package)
    rel = os.path.relpath(os.path.join(folder, "parts", os.path.basename(path)), folder)
    assert os.path.isfile(os.path.join(folder, rel))
    assert any(fnmatch.fnmatch(rel, pattern) for pattern in st["package-data"][package]), rel
