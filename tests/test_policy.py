"""Learned policies as controllers (quadfl.control.policy, quadfl.control.mlp, quadfl.sim.engine.policy_law):
the ONNX loader and the compiled forward pass on the shipped examples/hover.onnx, the compiled policy
law against the same policy flown in Python, contract refusals, the scenario and campaign forms, the
policy-hover verdict from its seed; and, where torch and stable-baselines3 are installed, the SB3 ->
ONNX -> compiled round trip, the TorchScript loader and a 2,000-step PPO smoke run."""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

onnx_missing = importlib.util.find_spec("onnx") is None or importlib.util.find_spec("onnxruntime") is None
needs_onnx = pytest.mark.skipif(onnx_missing, reason="onnx and onnxruntime (the test extra) are not installed")
torch_missing = importlib.util.find_spec("torch") is None or importlib.util.find_spec("stable_baselines3") is None
needs_torch = pytest.mark.skipif(
    torch_missing, reason="torch and stable-baselines3 are not installed (kept out of the test extra: several GB)"
)

EXAMPLES = ROOT / "examples"
HOVER_ONNX = EXAMPLES / "hover.onnx"
HOVER_ZIP = EXAMPLES / "hover.zip"
SCENARIO = ROOT / "src" / "quadfl" / "verify" / "campaigns" / "scenarios" / "policy-hover.toml"


def _scenario(duration: float | None = None):
    from quadfl.scenario.format import load_scenario

    sc = load_scenario(SCENARIO)
    return sc if duration is None else replace(sc, duration=duration)


def _observations(n: int, seed: int = 0) -> np.ndarray:
    """Observations of the contract's layout over the hover envelope: errors of +-1 m and +-1 m/s, a
    random rotation, rates of +-3 rad/s, previous actions in [-1, 1] (float32, as observe() makes them)."""
    from quadfl.control.contract import observe
    from quadfl.model.kinematics import rotation_matrix

    rng = np.random.default_rng(seed)
    att = rng.uniform(-0.6, 0.6, (n, 3))
    R = rotation_matrix(att)  # (n, 3, 3)
    return observe(
        rng.uniform(-1, 1, (n, 3)),
        rng.uniform(-1, 1, (n, 3)),
        R,
        rng.uniform(-3, 3, (n, 3)),
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        rng.uniform(-1, 1, (n, 4)),
    )


# ---- the ONNX loader and the compiled forward pass (no torch) ------------------------------------------


@needs_onnx
def test_shipped_onnx_is_an_mlp_and_the_compiled_pass_equals_onnxruntime():
    import onnxruntime as ort

    from quadfl.control.mlp import from_onnx

    prog = from_onnx(HOVER_ONNX)
    assert prog.n_in == 22 and prog.n_out == 4
    assert [op.split()[0] for op in prog.ops] == ["sub", "div", "clip", "dense", "tanh", "dense", "tanh", "dense"]
    x = _observations(2000)
    sess = ort.InferenceSession(str(HOVER_ONNX), providers=["CPUExecutionProvider"])
    ref = sess.run(None, {sess.get_inputs()[0].name: x.astype(np.float64)})[0]
    y = prog(x)
    # The graph is float64: the same operations in double precision, only the summation order of the
    # dense layers may differ from onnxruntime's (rounding ~1e-16 per term); 1e-6 is the stated bound.
    assert np.abs(y - ref).max() <= 1e-6
    assert np.abs(y - ref).max() > 0 or np.array_equal(y, ref)


@needs_onnx
def test_onnx_reader_handles_matmul_add_relu_float32_and_refuses_other_graphs(tmp_path):
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    from quadfl.control.mlp import NotAnMLP, from_onnx

    rng = np.random.default_rng(1)
    W1, b1 = rng.normal(size=(22, 16)).astype(np.float32), rng.normal(size=16).astype(np.float32)
    W2, b2 = rng.normal(size=(16, 4)).astype(np.float32), rng.normal(size=4).astype(np.float32)
    inits = [numpy_helper.from_array(a, n) for a, n in ((W1, "W1"), (b1, "b1"), (W2, "W2"), (b2, "b2"))]
    nodes = [
        helper.make_node("MatMul", ["obs", "W1"], ["h"]),
        helper.make_node("Add", ["h", "b1"], ["hb"]),
        helper.make_node("Relu", ["hb"], ["a"]),
        helper.make_node("MatMul", ["a", "W2"], ["o"]),
        helper.make_node("Add", ["b2", "o"], ["act"]),
    ]
    io = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 22])]
    out = [helper.make_tensor_value_info("act", TensorProto.FLOAT, ["N", 4])]
    model = helper.make_model(
        helper.make_graph(nodes, "g", io, out, inits), opset_imports=[helper.make_opsetid("", 17)]
    )
    model.ir_version = 9
    path = tmp_path / "relu.onnx"
    onnx.save(model, str(path))
    x = _observations(500, seed=2)
    ref = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"obs": x})[0]
    # float32 graph: onnxruntime sums in float32 (relative rounding 6e-8 per term, 22 and 16 terms of
    # order 1-10 here), the program in float64: agreement to float32 rounding of the sums.
    assert np.abs(from_onnx(path)(x) - ref).max() <= 1e-4 * max(1.0, np.abs(ref).max())
    # A softmax head is not an MLP the kernel runs: refused with the operation named.
    nodes.append(helper.make_node("Softmax", ["act"], ["p"]))
    g = helper.make_graph(nodes, "g", io, [helper.make_tensor_value_info("p", TensorProto.FLOAT, ["N", 4])], inits)
    m2 = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m2.ir_version = 9
    onnx.save(m2, str(tmp_path / "soft.onnx"))
    with pytest.raises(NotAnMLP, match="Softmax"):
        from_onnx(tmp_path / "soft.onnx")


@needs_onnx
def test_compiled_policy_law_equals_the_policy_flown_in_python():
    """The engine's policy law (observation, forward pass and ctbr map in the compiled loop) against
    the PolicyController's own step (onnxruntime, the contract's numpy map) in the batched loop."""
    from quadfl.control import resolve_controller
    from quadfl.sim.run.batch import batch_mode, simulate_batch

    sc = _scenario(2.0)
    spec = f"onnx:{HOVER_ONNX}"
    fast = resolve_controller(spec, sc.vehicle.params, sc.gains)
    slow = resolve_controller(spec, sc.vehicle.params, sc.gains, options={"compiled": False})
    assert batch_mode(fast) == "compiled" and batch_mode(slow) == "batched"
    ov = {
        "initial.position.x": np.array([0.3, -0.2, 0.0, 0.1]),
        "initial.position.z": np.array([1.2, 0.8, 1.0, 1.3]),
        "realism.wind.velocity.x": np.array([0.0, 1.0, -2.0, 0.5]),
        "realism.wind.drag": np.array([0.05, 0.05, 0.05, 0.05]),
    }
    a = simulate_batch(sc, 4, ov, controller=fast)
    b = simulate_batch(sc, 4, ov, controller=slow)
    assert list(a.status) == list(b.status) == ["completed"] * 4
    # Same arithmetic but for the order of a few sums (onnxruntime's dense layers, numpy's tanh): rounding
    # differences of ~1e-16 relative, which the stable closed loop does not amplify over 200 steps.
    for key in ("position", "attitude", "rotor_forces", "thrust", "torque"):
        assert np.allclose(a.arrays[key], b.arrays[key], rtol=0, atol=1e-9), key
    # The policy hovers: it is not flying the same wrong thing twice.
    final = np.linalg.norm(a.arrays["position"][:, -1] - [0.0, 0.0, 1.0], axis=1)
    assert final[0] < 0.2


@needs_onnx
def test_single_run_compiled_equals_the_batch():
    from quadfl.control import resolve_controller
    from quadfl.sim.run.batch import case, simulate_batch
    from quadfl.sim.run.simulate import simulate

    sc = _scenario(1.0)
    ctrl = resolve_controller(f"onnx:{HOVER_ONNX}", sc.vehicle.params, sc.gains)
    ov = {"initial.position.y": np.array([0.25])}
    batch = simulate_batch(sc, 1, ov, controller=ctrl)
    one, plant = case(sc, ov, 0)
    log = simulate(one, controller=ctrl, plant_params=plant)
    assert np.array_equal(log.position, batch.arrays["position"][0])


# ---- contracts and specs ------------------------------------------------------------------------------


@needs_onnx
def test_contract_mismatch_is_refused_naming_the_field(tmp_path):
    from quadfl.control import resolve_controller
    from quadfl.control.contract import ContractError
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.batch import simulate_batch

    sc = _scenario(0.5)
    ctrl = resolve_controller(f"onnx:{HOVER_ONNX}", sc.vehicle.params, sc.gains)
    fast = replace(sc, dt=0.005)  # 200 Hz control: the policy acts at 100 Hz
    with pytest.raises(ContractError, match=r"policy contract mismatch: control_rate: the policy's is 100, .* 200"):
        simulate_batch(fast, 1, controller=ctrl)
    cf = load_scenario("crazyflie-step")
    with pytest.raises(ContractError, match=r"vehicle: the policy's is 'paper', the environment's is"):
        simulate_batch(replace(cf, dt=0.01, duration=0.1), 1, controller=ctrl)
    # A contract in the scenario that disagrees with the file beside the policy: refused, naming the field.
    with pytest.raises(ContractError, match=r"action: the policy's is 'ctbr', the environment's is 'thrusts'"):
        resolve_controller(
            f"onnx:{HOVER_ONNX}", sc.vehicle.params, sc.gains, options={"contract": {"action": "thrusts"}}
        )
    # No contract anywhere: refused, saying where to put one.
    lone = tmp_path / "lone.onnx"
    lone.write_bytes(HOVER_ONNX.read_bytes())
    with pytest.raises(ContractError, match=r"no contract: write lone.policy.toml beside it"):
        resolve_controller(f"onnx:{lone}", sc.vehicle.params, sc.gains)
    # ... unless the scenario declares it.
    table = {"action": "ctbr", "control_rate": 100.0, "vehicle": "paper"}
    ok = resolve_controller(f"onnx:{lone}", sc.vehicle.params, sc.gains, options={"contract": table})
    assert ok.contract.action == "ctbr"


@needs_onnx
def test_scenario_controller_name_forms(tmp_path):
    from quadfl.scenario.format import load_scenario

    text = SCENARIO.read_text().replace(
        'engine = "mujoco"', 'engine = "mujoco"\n[controller]\nname = "onnx:pol/hover.onnx"'
    )
    (tmp_path / "pol").mkdir()
    for suffix in (".onnx", ".policy.toml"):
        (tmp_path / "pol" / f"hover{suffix}").write_bytes((EXAMPLES / f"hover{suffix}").read_bytes())
    f = tmp_path / "s.toml"
    f.write_text(text)
    sc = load_scenario(f)
    assert sc.controller == f"onnx:{(tmp_path / 'pol' / 'hover.onnx').as_posix()}"
    r = _cli("run", str(f), "--duration", "0.5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    f.write_text(text.replace("pol/hover.onnx", "pol/missing.onnx"))
    r = _cli("run", str(f), "--duration", "0.5", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "controller.name: no such policy file" in r.stderr and "missing.onnx" in r.stderr


def _cli(*args, cwd: Path):
    from conftest import run_main

    return run_main(*args, cwd=cwd, timeout=300)


# ---- the built-in campaign ------------------------------------------------------------------------------


@needs_onnx
def test_policy_hover_verdict_is_reproducible_from_its_seed():
    from importlib import resources

    from quadfl.verify.campaign import load_campaign
    from quadfl.verify.search import run_campaign

    camp = load_campaign("policy-hover")
    assert any(c.startswith("onnx:") for c in camp.controllers) and "paper" in camp.controllers
    with resources.as_file(resources.files("quadfl.verify").joinpath("campaigns", "policies", "hover.onnx")) as p:
        assert p.read_bytes() == HOVER_ONNX.read_bytes()  # the campaign flies the shipped policy
    small = replace(
        camp,
        search=replace(camp.search, budget=12),
        scenarios=tuple((label, replace(s, duration=4.0)) for label, s in camp.scenarios),
    )
    one, two = run_campaign(small, threads=1), run_campaign(small, threads=1)
    key = [
        (f.requirement, f.controller, f.passed, f.robustness, tuple(sorted(f.worst_parameters.items())))
        for f in one.findings
    ]
    assert key == [
        (f.requirement, f.controller, f.passed, f.robustness, tuple(sorted(f.worst_parameters.items())))
        for f in two.findings
    ]
    assert len(key) == 2 * len(camp.requirements)


# ---- with torch and stable-baselines3 -----------------------------------------------------------------


@needs_torch
def test_sb3_zip_to_onnx_to_compiled_forward_pass(tmp_path):
    """SB3 (the shipped zip with its VecNormalize statistics) -> ONNX (scripts/train_hover.py's export)
    -> the compiled program: equal to 1e-6; and the zip's own program (cast to float32 after the
    normalisation, as SB3 casts) against SB3's predict."""
    import sys

    import torch

    sys.path.insert(0, str(ROOT / "scripts"))
    import train_hover
    from quadfl.control import resolve_controller
    from quadfl.control.mlp import from_onnx

    sc = _scenario()
    ctrl = resolve_controller(f"policy:{HOVER_ZIP}", sc.vehicle.params, sc.gains)
    assert ctrl.program is not None
    x = _observations(1000, seed=3)
    sb3 = ctrl.actions(x)  # SB3's predict on VecNormalize'd observations, clipped to [-1, 1]
    # float32 network in SB3, float64 here after the same float32 input: float32 rounding of the sums.
    assert np.abs(np.clip(ctrl.program(x), -1, 1) - sb3).max() <= 1e-5

    import pickle

    from stable_baselines3 import PPO

    model = PPO.load(str(HOVER_ZIP), device="cpu")
    with open(EXAMPLES / "hover.vecnormalize.pkl", "rb") as fh:
        norm = pickle.load(fh)
    path = tmp_path / "rt.onnx"
    train_hover.export_onnx(model, norm, path)
    prog = from_onnx(path)
    # The same network in float64 in torch: the exported graph's semantics.
    policy = model.policy.double()
    xn = torch.as_tensor(np.clip((x - norm.obs_rms.mean) / np.sqrt(norm.obs_rms.var + norm.epsilon), -10, 10))
    with torch.no_grad():
        ref = policy.action_net(policy.mlp_extractor.forward_actor(xn)).numpy()
    assert np.abs(prog(x) - ref).max() <= 1e-6


@needs_torch
def test_torchscript_loader(tmp_path):
    import torch

    from quadfl.control import resolve_controller

    sc = _scenario()
    onnx_ctrl = resolve_controller(f"onnx:{HOVER_ONNX}", sc.vehicle.params, sc.gains)
    prog = onnx_ctrl.program
    # A TorchScript module of the same network (weights from the ONNX program's dense layers).
    layers, p, code = [], 5, prog.code
    for _ in range(int(code[1])):
        op, ni, no = int(code[p]), int(code[p + 1]), int(code[p + 2])
        p += 3
        if op == 1:
            lin = torch.nn.Linear(ni, no).double()
            lin.weight.data = torch.as_tensor(code[p : p + ni * no].reshape(no, ni).copy())
            lin.bias.data = torch.as_tensor(code[p + ni * no : p + ni * no + no].copy())
            layers.append(lin)
            p += ni * no + no
        elif op == 7:
            layers.append(torch.nn.Tanh())
        elif op in (3, 5):
            vec = torch.as_tensor(code[p : p + ni].copy())
            layers.append(_Elementwise(vec, op == 3))
            p += ni
        elif op == 6:
            layers.append(_Clip(float(code[p]), float(code[p + 1])))
            p += 2
    net = torch.nn.Sequential(_Double(), *layers)
    path = tmp_path / "hover.pt"
    torch.jit.script(net).save(str(path))
    (tmp_path / "hover.policy.toml").write_bytes((EXAMPLES / "hover.policy.toml").read_bytes())
    ts = resolve_controller(f"torchscript:{path}", sc.vehicle.params, sc.gains)
    assert ts.program is None
    x = _observations(200, seed=4)
    assert np.abs(ts.actions(x) - onnx_ctrl.actions(x)).max() <= 1e-9


class _Double(__import__("torch").nn.Module if not torch_missing else object):  # type: ignore[misc]
    def forward(self, x):
        return x.double()


class _Elementwise(__import__("torch").nn.Module if not torch_missing else object):  # type: ignore[misc]
    def __init__(self, c, subtract: bool):
        super().__init__()
        self.c = c
        self.subtract = subtract

    def forward(self, x):
        return x - self.c if self.subtract else x / self.c


class _Clip(__import__("torch").nn.Module if not torch_missing else object):  # type: ignore[misc]
    def __init__(self, lo: float, hi: float):
        super().__init__()
        self.lo, self.hi = lo, hi

    def forward(self, x):
        return x.clamp(self.lo, self.hi)


@needs_torch
def test_ppo_smoke_run_trains_and_flies_as_a_controller(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from quadfl.control import resolve_controller
    from quadfl.gym import make_sb3_vec_env
    from quadfl.sim.run.batch import simulate_batch

    torch.set_num_threads(1)
    env = make_sb3_vec_env("hover", 16, seed=0, scenario=str(SCENARIO), action="ctbr", episode_length=1.0, nthread=1)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=256,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[16, 16]),
    )
    model.learn(2000)
    assert model.num_timesteps >= 2000
    model.save(str(tmp_path / "smoke.zip"))
    env.contract.write(tmp_path / "smoke.policy.toml")
    sc = _scenario(0.5)
    ctrl = resolve_controller(f"policy:{tmp_path / 'smoke.zip'}", sc.vehicle.params, sc.gains)
    assert ctrl.program is not None  # an MlpPolicy: the compiled engine flies it
    res = simulate_batch(sc, 2, controller=ctrl)
    assert np.isfinite(res.arrays["position"][:, : res.rows.min()]).all()
