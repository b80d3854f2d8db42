"""Hostile vehicle inputs: numbers, MJCF size and content, physics the analytic
plant lacks. Every input is a Vehicle whose numbers are finite and valid (and whose MuJoCo model
flies as the analytic plant does, when it claims so), or one ``quadfl: error:`` line naming the key,
the element or the actuator -- never a traceback, a hang or MuJoCo's own stderr first.

The fuzz tests keep ``max_examples`` small for the suite; ``QUADFL_FUZZ_EXAMPLES=2000`` runs them
longer (the counts in the lead's notes came from such runs).
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadfl.errors import LogError, QuadflError, ScenarioError, VehicleError
from quadfl.model.params import MAX_MAGNITUDE, MIN_VALUE, QuadParams
from quadfl.model.state import QuadState
from quadfl.model.vehicle import MAX_MJCF_ELEMENTS, Vehicle, import_mjcf, parse_vehicle, vehicle_from_metadata
from quadfl.sim.plant import AnalyticPlant, held_command_gap, make_mujoco_plant

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "vehicles"
XFRAME = (EXAMPLES / "xframe.xml").read_text()
MICRO = (EXAMPLES / "micro-wrench.xml").read_text()
FUZZ = int(os.environ.get("QUADFL_FUZZ_EXAMPLES", "0")) or None


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.xml"
    path.write_text(text)
    return path


def _one_line(exc: BaseException, prefix: str) -> str:
    msg = str(exc)
    assert "\n" not in msg and msg.startswith(prefix), msg
    return msg


def test_bounds_are_mujocos():
    """The bounds are MuJoCo's own thresholds: mjMINVAL (its compile refuses smaller masses and
    moments) and 1e-3 of mjMAXVAL (where it declares a control or acceleration diverged)."""
    assert MIN_VALUE == mujoco.mjMINVAL
    assert MAX_MAGNITUDE == pytest.approx(1e-3 * mujoco.mjMAXVAL)


# ---- QuadParams: every refusal is a VehicleError (a QuadflError) naming the key ------------------------


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"g": -math.inf}, "g"),
        ({"g": math.nan}, "g"),
        ({"mass": math.nan}, "mass"),
        ({"mass": 1e-300}, "mass"),  # a denormal-scale mass: below mjMINVAL
        ({"mass": 1.7976931348623157e308}, "mass"),
        ({"mass": 9e6}, "mass"),  # within 1e7 kg, but m g / 4 = 2.2e7 N per rotor
        ({"Ixx": 1e-300, "Iyy": 1e-300, "Izz": 1e-300}, "inertia"),
        ({"Ixy": math.inf}, "Ixy"),
        ({"Izz": 5.0}, "inertia"),  # I1 + I2 < I3
        ({"c": 1e308}, "c"),
        ({"arm_length": -0.2}, "arm_length"),
        (
            {"frame": "custom", "rotor_positions_B": ((0.2, 0, 0), (0, -0.2, 0), (-0.2, 0, math.nan), (0, 0.2, 0))},
            "rotor_positions_B",
        ),
        ({"com_B": (0.0, math.inf, 0.0)}, "com_B"),
        ({"rotor_limits": ((0.0, math.nan),) * 4}, "rotor_limits"),
        ({"allocation_B": ((1.0, 1, 1, 1), (0, -1, 0, 1), (-1, 0, 1, 0), (-1, 1, -1, math.inf))}, "allocation_B"),
        ({"rotor_spin": (1.0, 1.0)}, "rotor_spin"),
        ({"c": 1e-12}, "allocation"),  # B's condition number 2e10
        ({"mass": 1e5, "Ixx": 1e-3, "Iyy": 1e-3, "Izz": 2e-3}, "inertia"),  # 1e5 kg on 1e-3 kg m^2: 5e7 rad/s^2
    ],
)
def test_quadparams_refusals_are_vehicle_errors(kw, key):
    with pytest.raises(VehicleError) as info:
        QuadParams(**kw)
    assert isinstance(info.value, QuadflError) and isinstance(info.value, ValueError)  # old callers catch ValueError
    assert info.value.key == key
    _one_line(info.value, f"{key}: ")


@pytest.mark.parametrize(
    "table, expected",
    [
        ({"mass": 1e-300, "inertia": [1, 1, 1]}, r"^vehicle\.mass: 1e-300 is at or below MuJoCo's mjMINVAL"),
        ({"mass": 5e-324, "inertia": [1, 1, 1]}, r"^vehicle\.mass: 5e-324 is at or below"),
        ({"mass": 1.7976931348623157e308, "inertia": [1, 1, 1]}, r"^vehicle\.mass: 1\.79.*e\+308 is beyond"),
        ({"mass": 1.0, "inertia": [1e-300, 1e-300, 1e-300]}, r"^vehicle\.inertia: principal moment .* mjMINVAL"),
        ({"mass": 1.0, "inertia": [1e308, 1e308, 1e308]}, r"^vehicle\.inertia: 1e\+308 is beyond"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "arm_length": 1e-6}, r"^vehicle\.arm_length: .* needs at least 0\.0001 m"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "c": 1e308}, r"^vehicle\.c: 1e\+308 is beyond"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "com": [0, 0, 1e300]}, r"^vehicle\.com: 1e\+300 is beyond"),
        (
            {"mass": 1.0, "inertia": [1, 1, 1], "rotor_positions": [[1e300, 0, 0], [0, -1, 0], [-1, 0, 0], [0, 1, 0]]},
            r"^vehicle\.rotor_positions: 1e\+300 is beyond",
        ),
        # found by the fuzz test: a COM 1 km off the origin made MuJoCo's mass matrix singular ("Inertia
        # matrix is too close to singular" on stderr) while the analytic plant flew on
        (
            {"mass": 1.0, "inertia": [0.01, 0.01, 0.02], "com": [0, 0, 1000]},
            r"^vehicle\.com: the COM 1000\.0 m .* 1e\+08 > 1e\+06",
        ),
    ],
)
def test_vehicle_table_numbers_are_one_line(table, expected):
    with pytest.raises(ScenarioError, match=expected) as info:
        parse_vehicle(table)
    _one_line(info.value, "vehicle.")


def test_cli_refuses_a_huge_mass_with_one_line(tmp_path, capsys):
    """mass = 1.8e308 used to run and exit 0 with NaN results; now `quadfl run` exits 2 with one line."""
    from quadfl.cli import main

    (tmp_path / "s.toml").write_text(
        'name = "heavy"\nduration = 0.1\ndt = 0.01\ngains = "CG1"\n'
        "[vehicle]\nmass = 1.7976931348623157e308\ninertia = [1, 1, 2]\n"
        '[initial]\nposition = [0, 0, 1]\n[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    assert main(["run", str(tmp_path / "s.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("quadfl: error: vehicle.mass: "), err


# ---- MJCF numbers -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "old, new, expected",
    [
        ('gear="0 0 1 0 0 -0.02"', 'gear="0 0 inf 0 0 -0.02"', r"actuator 'm1' gear is not finite"),
        ('gear="0 0 1 0 0 -0.02"', 'gear="0 0 nan 0 0 -0.02"', r"XML contains a 'NaN'"),
        ('gear="0 0 1 0 0 -0.02"', 'gear="0 0 1e300 0 0 -0.02"', r"actuator 'm1' gear has magnitude 1e\+300"),
        ('pos="0.12 -0.20 0"', 'pos="inf -0.20 0"', r"site 'r1' pos is not finite"),
        ('pos="0.12 -0.20 0"', 'pos="1e300 -0.20 0"', r"site 'r1' pos has magnitude 1e\+300"),
        ('gravity="0 0 -9.81"', 'gravity="0 0 -inf"', r"gravity \[0\.0, 0\.0, -inf\] is not finite"),
        ('mass="1.2"', 'mass="1e-300"', r"mjMINVAL Element name 'frame'"),  # MuJoCo's own line names the body
        ('mass="1.2"', 'mass="1e308"', r"body 'frame' mass has magnitude 1e\+308"),
        ('gravity="0 0 -9.81"', 'gravity="0 0 -1e300"', r"the vehicle's gravity: 1e\+300 is beyond"),
    ],
)
def test_mjcf_numbers_are_one_line_and_mujoco_stays_quiet(old, new, expected, tmp_path, capfd, monkeypatch):
    """Inf/NaN gears and sites used to reach `LinAlgError: SVD did not converge`, and MuJoCo printed
    "XML contains a 'NaN'" on stderr first: now one line naming the element, and nothing else."""
    monkeypatch.chdir(tmp_path)
    path = _write(tmp_path, "bad", XFRAME.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=expected) as info:
        import_mjcf(path)
    _one_line(info.value, "vehicle.mjcf: ")
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # MuJoCo's warnings are folded into the line, not printed
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# ---- MJCF size: refused from the XML, before MuJoCo parses or compiles -----------------------------------


_REP = (
    '<replicate count="{n}" offset="0 0 0.1"><body><geom size="0.01" contype="0" conaffinity="0"/></body></replicate>'
)


def _floor(text: str) -> str:
    return XFRAME.replace('<geom name="floor"', text + '<geom name="floor"', 1)


@pytest.mark.parametrize(
    "text, files, expected",
    [
        (_floor(_REP.format(n=30000)), {}, r'<replicate count="30000"> expands the model beyond 10000 elements'),
        (
            _floor(
                '<replicate count="1000" offset="1 0 0"><replicate count="1000" offset="0 1 0"><geom size="0.01"/>'
                "</replicate></replicate>"
            ),
            {},
            r'<replicate count="1000"> in <replicate count="1000"> expands .*\(1000000 copies',
        ),
        (
            _floor('<include file="inc.xml"/>'),
            {"inc.xml": "<mujoco>" + _REP.format(n=20000) + "</mujoco>"},
            r"inc\.xml: <replicate",
        ),
        (_floor('<include file="bad.xml"/>'), {}, r'<include file="bad\.xml"> includes itself'),
        (_floor("<frame>" * 5000 + "</frame>" * 5000), {}, r"<frame> is nested 101 deep"),
        (XFRAME.replace("<option", '<size memory="100G"/><option'), {}, r'<size memory="100G"> asks for more than'),
        (
            XFRAME.replace("<option", '<size nuserdata="10000000000"/><option'),
            {},
            r'<size nuserdata="10000000000"> is beyond',
        ),
        (
            XFRAME.replace(
                "<worldbody>",
                '<asset><texture name="t" builtin="checker" width="100000" height="100000"/></asset><worldbody>',
            ),
            {},
            r"<texture .* is beyond 16777216 texels",
        ),
        (
            XFRAME.replace(
                "<worldbody>", '<asset><hfield name="h" nrow="100000" ncol="100000" size="1 1 1 1"/></asset><worldbody>'
            ),
            {},
            r"<hfield .* is beyond 16777216 samples",
        ),
        (
            XFRAME.replace("<worldbody>", '<custom><numeric name="n" size="1000000000"/></custom><worldbody>'),
            {},
            r'<numeric size="1000000000"> is beyond',
        ),
        (XFRAME[:-20], {}, r"not well-formed XML"),
    ],
)
def test_oversized_mjcf_is_refused_before_mujoco_sees_it(text, files, expected, tmp_path, monkeypatch):
    """30,000 replicates or 1000 x 1000 nested ones compiled for minutes; the XML is now measured
    first (MuJoCo's parser is never called: it would raise here)."""
    for name, body in files.items():
        (tmp_path / name).write_text(body)
    path = _write(tmp_path, "bad", text)

    def never(*_a, **_k):
        raise AssertionError("MuJoCo parsed a model that the size check should have refused")

    monkeypatch.setattr(mujoco.MjSpec, "from_file", never)
    with pytest.raises(ScenarioError, match=expected) as info:
        import_mjcf(path)
    _one_line(info.value, "vehicle.mjcf: ")


def test_a_file_included_twice_is_not_called_a_cycle(tmp_path):
    """Two includes of one file are not a cycle: the size check lets MuJoCo judge them (it refuses a
    second include itself), and its reason is the line."""
    (tmp_path / "part.xml").write_text('<mujoco><custom><text name="t" data="x"/></custom></mujoco>')
    path = _write(
        tmp_path,
        "twice",
        XFRAME.replace("<worldbody>", '<include file="part.xml"/><worldbody>').replace(
            "</actuator>", '</actuator><include file="part.xml"/>'
        ),
    )
    with pytest.raises(ScenarioError, match="already included") as info:
        import_mjcf(path)
    _one_line(info.value, "vehicle.mjcf: cannot load")


def test_referenced_files_are_bounded(tmp_path, monkeypatch):
    """Meshes and textures are read and hulled while compiling: their total size is bounded (here
    with the bound lowered to 1 kB, so that the test writes no 32 MiB file)."""
    import quadfl.model.vehicle as vehicle

    monkeypatch.setattr(vehicle, "MAX_ASSET_BYTES", 1000)
    (tmp_path / "big.stl").write_bytes(b"\0" * 2000)
    path = _write(
        tmp_path, "mesh", XFRAME.replace("<worldbody>", '<asset><mesh name="m" file="big.stl"/></asset><worldbody>')
    )
    with pytest.raises(ScenarioError, match=r'<mesh file="big\.stl">\.\.\.\) exceed 1000 bytes') as info:
        import_mjcf(path)
    _one_line(info.value, "vehicle.mjcf: mesh.xml")


def test_a_model_within_the_bound_still_imports(tmp_path):
    """100 replicated bodies welded to the world (static scenery): accepted, same vehicle."""
    v = import_mjcf(_write(tmp_path, "scenery", _floor(_REP.format(n=100))))
    ref = import_mjcf(EXAMPLES / "xframe.xml")
    assert v.params == ref.params and MAX_MJCF_ELEMENTS == 10_000


def test_mujoco_compile_warnings_become_notices_not_stderr(tmp_path, capfd):
    """A missing texture decoder (a file with no extension) fails to compile: MuJoCo's reason in the
    one line, nothing on stderr."""
    (tmp_path / "noext").write_text("abc")
    path = _write(
        tmp_path, "tex", XFRAME.replace("<worldbody>", '<asset><texture name="t" file="noext"/></asset><worldbody>')
    )
    with pytest.raises(ScenarioError, match="does not compile") as info:
        import_mjcf(path)
    _one_line(info.value, "vehicle.mjcf: tex.xml")
    assert capfd.readouterr().err == ""


# ---- physics the analytic plant lacks: refused, never claimed cross-validated -----------------------------


_ACT = "</actuator>"
UNMODELLED = {
    "weld": (XFRAME.replace(_ACT, _ACT + '<equality><weld body1="frame"/></equality>'), r"1 equality constraint"),
    "connect": (
        XFRAME.replace(_ACT, _ACT + '<equality><connect body1="frame" anchor="0 0 0"/></equality>'),
        r"equality constraint",
    ),
    "refsite": (
        XFRAME.replace('<site name="r1"', '<site name="ref" quat="0.7071 0.7071 0 0"/><site name="r1"').replace(
            'site="r1"', 'site="r1" refsite="ref"'
        ),
        r"actuator 'm1' has a refsite",
    ),
    "tendon": (
        XFRAME.replace(_ACT, _ACT + '<tendon><spatial><site site="r1"/><site site="r2"/></spatial></tendon>'),
        r"1 tendon",
    ),
    "gravcomp": (
        XFRAME.replace('<body name="frame"', '<body name="frame" gravcomp="0.5"'),
        r"body 'frame' has gravcomp",
    ),
    "damping": (XFRAME.replace("<freejoint/>", '<joint type="free" damping="0.1"/>'), r"free joint has damping"),
    "armature": (XFRAME.replace("<freejoint/>", '<joint type="free" armature="0.01"/>'), r"free joint has armature"),
    "frictionloss": (
        XFRAME.replace("<freejoint/>", '<joint type="free" frictionloss="0.1"/>'),
        r"free joint has frictionloss",
    ),
    "stiffness": (XFRAME.replace("<freejoint/>", '<joint type="free" stiffness="1"/>'), r"free joint has stiffness"),
    "no gravity": (
        XFRAME.replace("<option", '<option><flag gravity="disable"/></option><option'),
        r"switches gravity off",
    ),
    "no actuation": (
        XFRAME.replace("<option", '<option><flag actuation="disable"/></option><option'),
        r"switches actuation off",
    ),
    "hinge child": (
        XFRAME.replace(
            '<site name="r1"', '<body><joint type="hinge"/><geom size="0.01" mass="0.01"/></body><site name="r1"'
        ),
        r"joint\(s\) besides the free joint",
    ),
    "sleep": (XFRAME.replace("<option", '<option><flag sleep="enable"/></option><option'), r"freeze a body at rest"),
    "filter": (
        XFRAME.replace('<general name="m1"', '<general name="m1" dyntype="filter" dynprm="0.02"'),
        r"not a plain",
    ),
    "velocity": (
        XFRAME.replace('<general name="m1"', '<general name="m1" biastype="affine" biasprm="0 0 -1"'),
        r"not a plain",
    ),
}


@pytest.mark.parametrize("case", list(UNMODELLED))
def test_unmodelled_physics_is_refused(case, tmp_path):
    """A weld used to be accepted with cross_validated: true although MuJoCo and the analytic plant
    differ by 0.088 m after 1 s, a rotated refsite by 5.95 m: each such element is now refused."""
    text, expected = UNMODELLED[case]
    with pytest.raises(ScenarioError, match=expected) as info:
        import_mjcf(_write(tmp_path, "bad", text))
    _one_line(info.value, "vehicle.mjcf: ")


def _held_gap_of(vehicle: Vehicle, dt: float = 0.004) -> float:
    gap, warnings = held_command_gap(vehicle, dt)
    assert warnings == 0
    return float(gap.max())


@pytest.mark.parametrize("case", ["weld", "refsite", "gravcomp", "damping"])
def test_the_comparison_sees_what_is_refused(case, tmp_path):
    """The agreement test below can fail: flying the refused model's MuJoCo physics (bypassing the
    importer: the accepted X frame's numbers on the mutated file) against the analytic plant under
    the same held commands leaves a gap of centimetres to metres (measured: weld 2.3 m, refsite 3.3 m,
    gravcomp 2.5 m, damping 0.49 m in position), where accepted models agree to 1e-9."""
    good = import_mjcf(EXAMPLES / "xframe.xml")
    path = _write(tmp_path, case, UNMODELLED[case][0])
    forged = Vehicle(params=good.params, kind="mjcf", name=case, mjcf_path=path, mjcf_sha256=None, body="frame")
    assert _held_gap_of(forged) > 1e-3


def _mutations() -> dict[str, str]:
    x = XFRAME
    return {
        "xframe": x,
        "micro-wrench": MICRO,
        # site turned 90 deg about its z: thrust and yaw moment still along body z
        "site turned about z": x.replace(
            '<site name="r1" pos="0.12 -0.20 0"/>',
            '<site name="r1" pos="0.12 -0.20 0" quat="0.7071068 0 0 0.7071068"/>',
        ),
        # site upside down with the gear's sign flipped: the same wrench
        "site flipped": x.replace(
            '<site name="r2" pos="-0.15 -0.18 0"/>', '<site name="r2" pos="-0.15 -0.18 0" quat="0 1 0 0"/>'
        ).replace(
            'gear="0 0 1 0 0 0.02"/>\n    <general name="m3"', 'gear="0 0 -1 0 0 -0.02"/>\n    <general name="m3"'
        ),
        # a welded child body with its own mass, inertia and a rotor site
        "child body": x.replace(
            '<site name="r4" pos="0.12 0.20 0"/>',
            '<body name="pod" pos="0.12 0.20 0.01" quat="0.9659258 0 0 0.2588190"><inertial pos="0.01 0 0" mass="0.1" '
            'diaginertia="1e-4 2e-4 2.5e-4"/><site name="r4" pos="0 0 -0.01"/></body>',
        ),
        # principal axes turned off the body axes, a gain of 2, a force range and a control range
        "inertial quat": x.replace(
            'fullinertia="0.02 0.03 0.045 0.002 -0.001 0.0015"',
            'quat="0.9238795 0.3826834 0 0" diaginertia="0.02 0.03 0.045"',
        ),
        "gain and ranges": x.replace(
            '<general name="m1" site="r1" gear="0 0 1 0 0 -0.02"/>',
            '<general name="m1" site="r1" gear="0 0 1 0 0 -0.02" gainprm="2" forcelimited="true" '
            'forcerange="-20 20" ctrllimited="true" ctrlrange="-10 10"/>',
        ),
        # the free body itself rotated in the world, and a heavy micro variant
        "body quat": x.replace(
            '<body name="frame" pos="0 0 1">', '<body name="frame" pos="0 0 1" quat="0.7071068 0 0.7071068 0">'
        ),
        "heavy micro": MICRO.replace('mass="0.027"', 'mass="0.03"').replace("-0.00001", "-0.00002"),
    }


@pytest.mark.parametrize("case", list(_mutations()))
def test_a_cross_validated_import_really_agrees(case, tmp_path):
    """Every accepted MJCF claims cross_validated: under the same held commands (hover +-15 %, body
    torques of a few rad/s^2) MuJoCo and eqs. (3)-(4) with the imported mass, COM, tensor and B
    agree to RK4 truncation: below 1e-8 at dt = 4 ms (measured 1e-11..1e-9; a wrong number leaves
    centimetres, see the test above), and falling ~16x when dt halves (4th order)."""
    v = import_mjcf(_write(tmp_path, "m", _mutations()[case]))
    assert v.cross_validated
    coarse, fine = _held_gap_of(v, 0.004), _held_gap_of(v, 0.002)
    assert coarse < 1e-8, coarse
    assert 10.0 < coarse / fine < 25.0, (coarse, fine)  # measured 16.0-16.1


def test_an_unnamed_free_body_is_one_line(tmp_path):
    """Found by the MJCF fuzz test: body name="" imported, then failed to build with a TypeError."""
    with pytest.raises(ScenarioError, match="the free body has no name") as info:
        import_mjcf(_write(tmp_path, "anon", XFRAME.replace('<body name="frame"', '<body name=""')))
    _one_line(info.value, "vehicle.mjcf: anon.xml")


def test_forcerange_becomes_command_limits(tmp_path):
    """MuJoCo clamps gain * ctrl to forcerange: the vehicle's command limits are forcerange / gain,
    within ctrlrange, so quadfl's own clamp is MuJoCo's."""
    text = XFRAME.replace(
        '<general name="m1" site="r1" gear="0 0 1 0 0 -0.02"/>',
        '<general name="m1" site="r1" gear="0 0 1 0 0 -0.02" gainprm="2" forcelimited="true" '
        'forcerange="-1 4" ctrllimited="true" ctrlrange="-10 1.5"/>',
    )
    v = import_mjcf(_write(tmp_path, "fr", text))
    assert v.params.rotor_limits[0] == (-0.5, 1.5)
    assert v.params.rotor_limits[1] == (-math.inf, math.inf)


def test_a_file_changed_after_import_is_refused_at_build(tmp_path):
    path = _write(tmp_path, "x", XFRAME)
    v = import_mjcf(path)
    path.write_text(XFRAME.replace('mass="1.2"', 'mass="1.5"'))
    with pytest.raises(ScenarioError, match="changed since it was imported") as info:
        v.build_model(0.01)
    _one_line(info.value, "vehicle.mjcf: ")


def test_generated_model_of_an_explicit_allocation_is_one_line():
    """A parameter vehicle with only an explicit B (e.g. from a doctored log) has no geometry to draw."""
    md = {
        "kind": "parameters",
        "params": {**QuadParams().as_dict(), "frame": "custom", "allocation_B": QuadParams().mixer.tolist()},
    }
    v = vehicle_from_metadata(md)
    with pytest.raises(ScenarioError, match="explicit allocation B") as info:
        v.build_model(0.01)
    _one_line(info.value, "vehicle: ")


@pytest.mark.parametrize(
    "md",
    [
        [1, 2],
        {"kind": "mjcf", "mjcf": 3},
        {"kind": "parameters", "params": {"mass": "x"}},
        {"kind": "parameters", "params": {"wings": 2}},
        {"kind": "parameters"},
        {"kind": "parameters", "params": {"mass": 1.0, "com_B": ["a", 0, 0]}},
    ],
)
def test_malformed_vehicle_metadata_is_a_log_error(md):
    with pytest.raises(LogError) as info:
        vehicle_from_metadata(md)
    _one_line(info.value, "log metadata: vehicle")


# ---- property tests ----------------------------------------------------------------------------------

_HOSTILE_NUMBERS = [
    0,
    0.0,
    -0.0,
    5e-324,
    1e-310,
    1e-300,
    1e-15,
    1e-16,
    1e308,
    1.7976931348623157e308,
    -1e308,
    math.inf,
    -math.inf,
    math.nan,
    -1,
    -1e-3,
    1e7,
    1e8,
    True,
    1e-5,
    1e-3,
    0.05,
    0.5,
    3.0,
    1e3,
    1e6,
]  # and plausible ones, so that some tables fly
_HOSTILE = st.one_of(
    st.sampled_from(_HOSTILE_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=4),
    st.none(),
    st.lists(st.sampled_from(_HOSTILE_NUMBERS + [1.0, 0.2]), max_size=5),
    st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4), max_size=5),
)
_BASES = [
    {"preset": "iris"},
    {"preset": "crazyflie"},
    {"mass": 1.0, "inertia": [0.01, 0.01, 0.018], "arm_length": 0.2, "c": 0.01, "frame": "x", "rotor_limits": [0, 8]},
    {
        "mass": 1.0,
        "inertia": [[0.01, 0.001, 0], [0.001, 0.012, 0], [0, 0, 0.02]],
        "c": 0.01,
        "com": [0, 0, 0.01],
        "rotor_positions": [[0.1, -0.2, 0], [-0.1, -0.2, 0], [-0.1, 0.2, 0], [0.1, 0.2, 0]],
        "rotor_spin": [-1, 1, -1, 1],
    },
]
_TABLE_KEYS = ["mass", "inertia", "arm_length", "c", "frame", "rotor_positions", "rotor_spin", "rotor_limits", "com"]


_NUMBER = st.one_of(st.sampled_from(_HOSTILE_NUMBERS), st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def _mutated_table(draw):
    """A valid table with one or two changes: mostly one number (a scalar, or one entry of a list or
    of a row) replaced by a hostile number or scaled by 1e-4..1e4; sometimes a whole value by anything."""
    table = {k: (v.copy() if isinstance(v, list) else v) for k, v in draw(st.sampled_from(_BASES)).items()}
    for _ in range(draw(st.integers(1, 2))):
        key = draw(st.sampled_from(_TABLE_KEYS))
        old = table.get(key)
        if old is None or isinstance(old, str) or old == [] or draw(st.integers(0, 3)) == 0:
            table[key] = draw(_HOSTILE)
            continue
        hostile = draw(st.booleans())
        scale = 10.0 ** draw(st.floats(-4, 4))  # or a plausible number: the old one scaled by 1e-4..1e4

        def changed(x, hostile=hostile, scale=scale):  # this iteration's draws
            if hostile or isinstance(x, bool) or not isinstance(x, int | float):
                return draw(_NUMBER)
            return x * scale if x else scale * 1e-2

        if isinstance(old, list):
            old = [row.copy() if isinstance(row, list) else row for row in old]
            i = draw(st.integers(0, len(old) - 1))
            if isinstance(old[i], list) and old[i]:
                j = draw(st.integers(0, len(old[i]) - 1))
                old[i][j] = changed(old[i][j])
            else:
                old[i] = changed(old[i])
            table[key] = old
        else:
            table[key] = changed(old)
    return table


def _check_flies(v: Vehicle) -> None:
    """A Vehicle's numbers are finite and valid, its model compiles, and 0.1 s of gently held
    commands leave MuJoCo and the analytic plant finite, without a MuJoCo warning, and together."""
    p = v.params
    for arr in (p.inertia, p.inertia_inverse, p.mixer, p.mixer_inverse, p.hover_forces, p.com):
        assert np.all(np.isfinite(arr))
    assert MIN_VALUE < p.mass <= MAX_MAGNITUDE and np.linalg.eigvalsh(p.inertia)[0] > MIN_VALUE
    assert np.abs(p.hover_forces).max() <= MAX_MAGNITUDE
    if p.limits is not None:
        assert not np.any(np.isnan(p.limits)) and np.all(p.limits[:, 0] < p.limits[:, 1])
    dt = 0.005
    mj, an = make_mujoco_plant(dt, v), AnalyticPlant(dt, p)
    # 5 % above hover and body torques of 0.5 rad/s^2 about each axis: a gentle motion on any
    # vehicle's scale (0.05 rad/s after 0.1 s), where RK4's truncation is far below rounding
    f = p.mixer_inverse @ np.array([1.05 * p.hover_thrust, *(0.5 * np.diag(p.inertia))])
    if p.limits is not None and np.any((f < p.limits[:, 0]) | (f > p.limits[:, 1])):
        return  # beyond the actuator limits (an MJCF's ctrlrange / forcerange): MuJoCo would clamp, as quadfl does
    x0 = QuadState(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([0.1, -0.1, 0.2]), np.zeros(3))
    mj.reset(x0)
    an.reset(x0)
    for _ in range(20):
        mj.step(f)
        an.step(f)
    a, b = mj.measure().as_vector(), an.measure().as_vector()
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    assert sum(w.number for w in mj.data.warning) == 0
    # rounding only (a wrong mass, COM or B leaves 1e-4 or more), relative to the vehicle's size (the
    # COM read-out rotates its offset from the body origin) and to the cancellation in the commands:
    # where the torques need forces far above the weight (a light body with a large inertia), the
    # thrust is their small difference, rounded at eps |f|
    size = (
        1.0 + float(np.abs(p.com).max()) + (float(np.abs(p.rotor_positions).max()) if p.allocation_B is None else 0.0)
    )
    cancellation = max(1.0, float(np.abs(f).max() / p.hover_thrust))
    assert np.abs(a - b).max() < 1e-9 * size * cancellation, (np.abs(a - b).max(), size, cancellation)


@settings(
    max_examples=FUZZ or 60,
    deadline=3000,
    derandomize=FUZZ is None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(_mutated_table())
def test_fuzz_vehicle_tables(table):
    """0, denormals, 1e308, inf, NaN, negatives, strings, wrong shapes in any [vehicle] number or in
    one entry of a list: a Vehicle that flies (finite, valid, MuJoCo = analytic), or one line."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy warning would precede the line: a failure
        try:
            v = parse_vehicle(table)
        except ScenarioError as exc:
            _one_line(exc, "vehicle")
            return
    _check_flies(v)


_FIELDS = [
    "mass",
    "Ixx",
    "Iyy",
    "Izz",
    "Ixy",
    "Ixz",
    "Iyz",
    "g",
    "c",
    "arm_length",
    "frame",
    "rotor_positions_B",
    "rotor_spin",
    "com_B",
    "allocation_B",
    "rotor_limits",
]
_ANY = st.one_of(
    _NUMBER,
    st.text(max_size=3),
    st.none(),
    st.booleans(),
    st.lists(st.one_of(_NUMBER, st.lists(_NUMBER, min_size=0, max_size=5)), max_size=5).map(tuple),
)


@settings(
    max_examples=FUZZ or 100, deadline=3000, derandomize=FUZZ is None, suppress_health_check=[HealthCheck.too_slow]
)
@given(st.dictionaries(st.sampled_from(_FIELDS), _ANY, max_size=3))
def test_fuzz_quadparams(kw):
    """QuadParams itself, any field set to anything: valid finite numbers, or a VehicleError (a
    QuadflError) naming the field -- never a bare ValueError, TypeError or a numpy warning."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow or invalid-value warning would be a failure
        try:
            p = QuadParams(**kw)
        except VehicleError as exc:
            assert exc.key and "\n" not in str(exc) and str(exc).startswith(exc.key + ": "), str(exc)
            return
    for arr in (p.inertia, p.inertia_inverse, p.mixer, p.mixer_inverse, p.hover_forces, p.com, p.rotor_positions):
        assert np.all(np.isfinite(arr))


_EXTRA_ATTRS = {
    "body": ["gravcomp", "quat", "pos", "euler"],
    "inertial": ["quat", "pos", "diaginertia", "mass"],
    "site": ["quat", "pos", "euler", "size"],
    "general": [
        "gainprm",
        "biasprm",
        "dynprm",
        "ctrlrange",
        "forcerange",
        "ctrllimited",
        "forcelimited",
        "refsite",
        "gaintype",
    ],
    "option": ["viscosity", "wind", "timestep", "integrator"],
    "freejoint": ["name", "align"],
    "geom": ["mass", "density", "size", "type"],
}
_HOSTILE_ATTR = st.one_of(
    st.sampled_from(
        [
            "0",
            "-0",
            "1e-300",
            "5e-324",
            "1e-16",
            "1e308",
            "-1e308",
            "inf",
            "-inf",
            "nan",
            "-1",
            "abc",
            "",
            "1 2",
            "0 0 0 0 0 0 0 0 0 0",
            "true",
            "false",
            "r1",
            "frame",
            "1e7",
            "1e9",
            "0.01",
            "2",
            "0.1 0.2 0.3",
            "1 0 0 0",
            "0.5 0.5 0.5 0.5",
            "-0.05 0 0.1",
        ]
    ),
    st.lists(
        st.sampled_from(["0", "1", "-1", "1e308", "nan", "inf", "1e-300", "0.5", "-0.02"]), min_size=1, max_size=10
    ).map(" ".join),
)
_INSERTS = [
    '<equality><weld body1="frame"/></equality>',
    '<replicate count="30000"><geom size="0.1"/></replicate>',
    '<tendon><spatial><site site="r1"/><site site="r2"/></spatial></tendon>',
    '<include file="nope.xml"/>',
    '<size memory="1T"/>',
    '<contact><exclude body1="frame" body2="world"/></contact>',
    '<keyframe><key qpos="nan"/></keyframe>',
]


@st.composite
def _mutated_mjcf(draw):
    root = ET.fromstring(XFRAME)
    elements = list(root.iter())
    for _ in range(draw(st.integers(1, 2))):
        elem = elements[draw(st.integers(0, len(elements) - 1))]
        attrs = sorted(set(elem.attrib) | set(_EXTRA_ATTRS.get(elem.tag, [])))
        if not attrs:
            continue
        elem.set(draw(st.sampled_from(attrs)), draw(_HOSTILE_ATTR))
    text = ET.tostring(root, encoding="unicode")
    if draw(st.integers(0, 4)) == 0:
        text = text.replace("</mujoco>", draw(st.sampled_from(_INSERTS)) + "</mujoco>")
    return text


@settings(
    max_examples=FUZZ or 60,
    deadline=3000,
    derandomize=FUZZ is None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
)
@given(text=_mutated_mjcf())
def test_fuzz_mjcf_attributes(text, tmp_path):
    """examples/vehicles/xframe.xml with one or two attributes (existing or added) set to hostile
    values, sometimes with an unsupported element: a Vehicle that flies as the analytic plant does
    (it claims cross_validated), or one line, with nothing from MuJoCo on stderr before it."""
    import warnings

    path = _write(tmp_path, "fuzz", text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy or MuJoCo warning would precede the line: a failure
        try:
            v = import_mjcf(path)
        except ScenarioError as exc:
            _one_line(exc, "vehicle.")
            return
    assert v.cross_validated
    _check_flies(v)


@pytest.mark.parametrize("name", [math.nan, 3, "", " ", "a" * 81, "two\nlines", ["x"]])
def test_a_vehicle_name_must_be_one_line_of_text(name):
    """A name is printed in summaries, labels and `check`'s verdict: `name = nan` once read
    'vehicle nan' in a FEASIBLE line, which a reader takes for a non-finite result."""
    with pytest.raises(ScenarioError, match=r"^vehicle\.name: expected a name"):
        parse_vehicle({"preset": "crazyflie", "name": name})
    assert parse_vehicle({"preset": "crazyflie", "name": "my quad"}).name == "my quad"


def test_an_unknown_vehicle_key_suggests_the_nearest():
    with pytest.raises(ScenarioError, match=r"^vehicle\.mas: unknown key; did you mean 'mass'\?"):
        parse_vehicle({"mas": 1.0, "inertia": [0.01, 0.01, 0.02]})
    with pytest.raises(ScenarioError, match=r"^vehicle\.mass: not allowed with vehicle\.mjcf; parameters come from"):
        parse_vehicle({"mjcf": "x.xml", "mass": 1.0})


# ---- a vehicle TOML file (--vehicle FILE.toml) --------------------------------------------------------

SYNTHETIC_FLIGHT = Path(__file__).resolve().parent / "data" / "flights" / "synthetic_neural_fly.csv.gz"


def test_run_flies_the_vehicle_quadfl_identify_wrote(tmp_path, capsys):
    """``quadfl identify --out v.toml`` then ``quadfl run sim1 --vehicle v.toml``: the run's log carries the
    identified vehicle (its name, the --mass given to identify, the fitted thrust bound and aerodynamics),
    read from the file, not the scenario's paper vehicle."""
    import tomllib

    from quadfl.cli import main
    from quadfl.log import load_log

    out = tmp_path / "v.toml"
    args = ["identify", str(SYNTHETIC_FLIGHT), "--vehicle", "iris", "--mass", "2.645", "--out", str(out)]
    assert main(args) == 0
    table = tomllib.loads(out.read_text())["vehicle"]
    log_path = tmp_path / "run.npz"
    args = ["run", "sim1", "--duration", "0.5", "--vehicle", str(out), "--quiet", "--out", str(log_path)]
    assert main(args) == 0
    capsys.readouterr()
    md = load_log(log_path).metadata["vehicle"]
    assert md["name"] == table["name"] == "iris-identified"
    assert md["params"]["mass"] == table["mass"] == 2.645  # the --mass given to identify, through the file
    assert md["params"]["rotor_limits"][0] == table["rotor_limits"]  # the fitted thrust bound, exactly
    assert md["aero"]["k_z"] == table["aero"]["k_z"] and md["rotor"] == table["rotor"]


@pytest.mark.parametrize(
    "text, expected",
    [
        (None, r"--vehicle: no such file '.*v\.toml'"),
        ('name = "x"\n', r"--vehicle: '.*v\.toml' has no \[vehicle\] table"),
        ("[vehicle\nmass = 1\n", r"--vehicle: .*v\.toml is not valid TOML \("),
        ("[vehicle]\nmass = -1.0\n", r"--vehicle v\.toml: vehicle\.mass: "),
        ("[vehicle]\nmas = 1.0\n", r"--vehicle v\.toml: vehicle\.mas: unknown key"),
        ("[vehicle]\npreset = 'iris'\n[vehicle.aero]\nc_Dx = 'a'\n", r"--vehicle v\.toml: vehicle\.aero\.c_Dx: "),
    ],
)
def test_a_bad_vehicle_file_is_one_line(text, expected, tmp_path, capsys):
    from quadfl.cli import main

    path = tmp_path / "v.toml"
    if text is not None:
        path.write_text(text)
    assert main(["run", "sim1", "--duration", "0.01", "--quiet", "--vehicle", str(path)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and captured.out == "", captured
    assert re.match("quadfl: error: " + expected, err[0]), err[0]


def test_a_vehicle_option_of_another_kind_is_one_line():
    from quadfl.model.vehicle import vehicle_from_option

    with pytest.raises(ScenarioError, match=r"^--vehicle: 'v\.json' is neither a preset .* nor a vehicle TOML"):
        vehicle_from_option("v.json")
