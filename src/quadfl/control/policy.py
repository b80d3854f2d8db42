"""Learned policies flown as quadfl controllers: ``[controller] name = "policy:FILE.zip"``,
``"onnx:FILE.onnx"`` or ``"torchscript:FILE.pt"``.

A policy maps the observation of :mod:`quadfl.control.contract` (position and velocity errors, the
attitude, body rates and the previous action) to four actions in [-1, 1], which the contract's
action map turns into rotor forces on the controller's nominal vehicle. The contract travels with
the policy: a TOML file beside it, ``FILE.policy.toml`` (``[contract]``, :class:`PolicyContract`), or
the scenario's ``[controller] options.contract`` table; where both exist they must agree. Flown in a
scenario, the policy's control rate and vehicle must be the scenario's (1 / control_dt, the
``[vehicle]``'s name); any field that differs is refused with one line naming it
(:func:`check_flown`).

The loaders:

* ``policy:FILE.zip``: a stable-baselines3 model (PPO by default; ``options.algorithm`` names
  another), with its ``VecNormalize`` statistics where saved beside it (``FILE.vecnormalize.pkl``),
  loaded with ``training = False``: the observation is normalised as SB3 normalises it, and the
  action is the deterministic one, clipped to the action space (SB3's ``predict``).
* ``onnx:FILE.onnx``: onnxruntime on the first output of the graph. SB3's documented export returns
  the network's raw (normalised) actions without the clip or unscale that ``predict`` applies; the
  loader applies them (clip to [-1, 1]; with ``options.squashed = true`` the output is taken as tanh-
  squashed and unscaled from [-1, 1] to the action space, which is [-1, 1] here: the same).
* ``torchscript:FILE.pt``: ``torch.jit.load``, called on a float32 tensor.

Batched inference: :class:`PolicyController` declares ``batched = True``, so ``simulate_batch`` and
``quadfl verify`` call it once per control step for all simulations (one forward pass). Where the
network is a common MLP (:mod:`quadfl.control.mlp`: an SB3 ``MlpPolicy``, or an ONNX graph of dense
layers, tanh/ReLU and elementwise constants), :attr:`PolicyController.program` holds it as a flat
program, and the compiled engine runs the whole step (observation, forward pass, action map) in its
loop (:mod:`quadfl.sim.engine.policy_law`), so a campaign over the policy runs at engine speed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.control.api import Command
from quadfl.control.contract import (
    ACTION_SIZE,
    ActionMap,
    ContractError,
    PolicyContract,
    observe,
)
from quadfl.control.gains import Gains
from quadfl.control.loader import ControllerError
from quadfl.control.mlp import NotAnMLP, Program, from_layers, from_onnx
from quadfl.model.params import QuadParams

__all__ = [
    "POLICY_KINDS",
    "PolicyController",
    "is_policy_spec",
    "split_policy_spec",
    "resolve_policy_path",
    "contract_path",
    "load_policy",
    "check_flown",
    "find_policy",
    "scenario_contract",
]

POLICY_KINDS = ("policy", "onnx", "torchscript")
"""The ``[controller] name`` prefixes of a learned policy: SB3 ``.zip``, ONNX, TorchScript."""

_SUFFIX = {"policy": ".zip", "onnx": ".onnx", "torchscript": ".pt"}


def is_policy_spec(spec: object) -> bool:
    """Whether ``spec`` names a learned policy (``policy:``, ``onnx:`` or ``torchscript:`` + a path)."""
    return isinstance(spec, str) and spec.partition(":")[0] in POLICY_KINDS and spec.partition(":")[2] != ""


def split_policy_spec(spec: str) -> tuple[str, str]:
    """(kind, path) of a policy spec."""
    kind, _, path = spec.partition(":")
    return kind, path


def resolve_policy_path(spec: str, base_dir: str | Path | None, key: str = "controller.name") -> str:
    """The spec with its path made absolute against ``base_dir`` (a scenario's or campaign's folder),
    checked to exist; a one-line :class:`ControllerError` naming ``key`` otherwise."""
    kind, path = split_policy_spec(spec)
    p = Path(path)
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    if not p.is_file():
        raise ControllerError(f"{key}: no such policy file {str(p)!r}")
    return f"{kind}:{p.as_posix()}"


def contract_path(policy_file: str | Path) -> Path:
    """Where a policy's contract lives: ``FILE.policy.toml`` beside ``FILE.zip`` / ``.onnx`` / ``.pt``."""
    p = Path(policy_file)
    return p.with_name(p.stem + ".policy.toml")


# ---- the controller ------------------------------------------------------------------------------


class PolicyController:
    """A learned policy as a batched quadfl controller (module docstring).

    Each control step: the observation of every simulation (:func:`quadfl.control.contract.observe`,
    float32) with the previous action, one forward pass for all of them (``forward``: (N, n_obs)
    float32 -> (N, 4)), the actions clipped to [-1, 1], and the contract's action map on the nominal
    vehicle ``params`` (rotor forces within [0, inf) or the vehicle's rotor limits). The command
    logs the thrust and torque of the forces flown, B f; no thrust rate.

    Attributes
    ----------
    name : ``policy``, the label in logs and verdicts is the file's stem.
    contract : the policy's :class:`~quadfl.control.contract.PolicyContract`.
    params : the nominal vehicle (the action map's).
    gains : the scenario's gains (unused; kept so the runners can name them).
    program : the network as a :class:`~quadfl.control.mlp.Program` where it is a common MLP (the
        compiled engine then runs it), else None (the forward pass runs in its own runtime).
    source : the policy file.
    """

    batched = True

    def __init__(
        self,
        forward: Callable[[np.ndarray], np.ndarray],
        contract: PolicyContract,
        params: QuadParams,
        gains: Gains | None = None,
        *,
        program: Program | None = None,
        source: str = "",
        contract_source: str = "",
    ):
        self.name = Path(source).stem or "policy"
        self.forward = forward
        self.contract = contract
        self.params = params
        self.gains = gains
        self.program = program
        self.source = source
        self.contract_source = contract_source or source
        self.action_map = ActionMap.build(contract.action, params, contract.scaling)
        if program is not None and (program.n_in != contract.observation_size or program.n_out != ACTION_SIZE):
            raise ContractError(
                f"{self.contract_source}: the network takes {program.n_in} numbers and returns {program.n_out}; "
                f"the contract's observation has {contract.observation_size} and actions {ACTION_SIZE}"
            )
        self._prev: np.ndarray | None = None
        self._checked_dt: float | None = None

    def reset(self) -> None:
        """Forget the previous action (zeros at the next step)."""
        self._prev = None

    def check_rate(self, control_dt: float) -> None:
        """Refuse (one line) a control period other than the contract's 1 / control_rate."""
        if self._checked_dt == control_dt:
            return
        mine = self.contract
        env = mine.with_changes(control_rate=1.0 / float(control_dt))
        mine.check(env, where=self.contract_source)
        self._checked_dt = control_dt

    def observation(self, state, ref) -> np.ndarray:
        """The (N, n_obs) float32 observation of a batched state and reference."""
        n = np.shape(state.position)[0]
        if self._prev is None or self._prev.shape[0] != n:
            self._prev = np.zeros((n, ACTION_SIZE))
        att = state.rotation if self.contract.attitude == "rotation" else state.quaternion
        pos = np.asarray(ref.position)
        return observe(
            state.position,
            state.velocity,
            att,
            state.body_rate,
            pos[:, 0],
            pos[:, 1],
            self._prev,
            encoding=self.contract.attitude,
        )

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """(N, 4) actions in [-1, 1] of (N, n_obs) observations: one forward pass, clipped."""
        a = np.asarray(self.forward(obs), dtype=float).reshape(obs.shape[0], -1)
        if a.shape[1] != ACTION_SIZE:
            raise ControllerError(f"policy {self.source}: returned {a.shape[1]} actions, the contract has 4")
        return np.clip(a, -1.0, 1.0)

    def step(self, t, state, ref, dt):
        self.check_rate(dt)
        obs = self.observation(state, ref)
        a = self.actions(obs)
        forces, _ = self.action_map.forces(a, state.body_rate)
        self._prev = a
        B = self.action_map.mixer  # the wrench of the forces flown, B f, summed left to right
        u, t0, t1, t2 = (
            B[r, 0] * forces[:, 0] + B[r, 1] * forces[:, 1] + B[r, 2] * forces[:, 2] + B[r, 3] * forces[:, 3]
            for r in range(4)
        )
        return Command(rotor_forces=forces, thrust=u, torque=np.stack([t0, t1, t2], axis=1), thrust_rate=math.nan)


# ---- loading ---------------------------------------------------------------------------------------


def scenario_contract(table: Any, where: str = "controller.options.contract") -> PolicyContract:
    """A contract given in a scenario (``[controller] options.contract``), checked."""
    if isinstance(table, PolicyContract):
        return table
    try:
        return PolicyContract.from_dict(table, where=where)
    except ContractError as e:
        raise ContractError(str(e)) from None


def _contract(path: Path, given: Any) -> tuple[PolicyContract, str]:
    """The policy's contract: the file beside it and/or the scenario's table (they must agree)."""
    beside = contract_path(path)
    own = PolicyContract.read(beside) if beside.is_file() else None
    declared = scenario_contract(given) if given is not None else None
    if own is None and declared is None:
        raise ContractError(
            f"{path}: no contract: write {beside.name} beside it ([contract], quadfl.control.contract) or give "
            "[controller] options.contract in the scenario"
        )
    if own is not None and declared is not None:
        own.check(declared, where=f"{beside} against controller.options.contract")
    if own is not None:
        return own, str(beside)
    assert declared is not None
    return declared, "controller.options.contract"


def load_policy(
    spec: str,
    params: QuadParams,
    gains: Gains | None = None,
    options: Mapping[str, Any] | None = None,
    *,
    option: str = "controller.name",
) -> PolicyController:
    """Build the :class:`PolicyController` of a spec (``policy:``, ``onnx:``, ``torchscript:`` + path).

    ``options`` (``[controller] options``): ``contract`` (a table, see the module docstring),
    ``algorithm`` (SB3: ``PPO``, ``A2C``, ``SAC``, ``TD3``, ``DDPG``), ``squashed`` (ONNX), ``output``
    (ONNX: the output's name or index), ``compiled`` (false: never run the network in the compiled
    engine). Every problem is one line (:class:`ControllerError` or :class:`ContractError`)."""
    kind, path_text = split_policy_spec(spec)
    opts = dict(options or {})
    known = {"contract", "algorithm", "squashed", "output", "compiled"}
    for key in opts:
        if key not in known:
            raise ControllerError(
                f"controller.options.{key}: a {kind}: policy takes no option {key!r} "
                f"(it takes {', '.join(sorted(known))})"
            )
    path = Path(path_text)
    if not path.is_file():
        raise ControllerError(f"{option}: no such policy file {path_text!r}")
    if path.suffix != _SUFFIX[kind]:
        raise ControllerError(f"{option}: a {kind}: policy is a {_SUFFIX[kind]} file, got {path.name!r}")
    contract, where = _contract(path, opts.get("contract"))
    if kind == "policy":
        forward, program = _load_sb3(path, str(opts.get("algorithm", "PPO")), contract)
    elif kind == "onnx":
        forward, program = _load_onnx(path, opts.get("output", 0), bool(opts.get("squashed", False)))
    else:
        forward, program = _load_torchscript(path), None
    if opts.get("compiled", True) is False:
        program = None
    return PolicyController(forward, contract, params, gains, program=program, source=str(path), contract_source=where)


def _load_onnx(path: Path, output: Any, squashed: bool):
    try:
        import onnxruntime as ort
    except ImportError:
        raise ControllerError(f"{path}: an onnx: policy needs onnxruntime (pip install onnxruntime)") from None
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ControllerError(f"{path}: onnxruntime cannot load it: {' '.join(str(exc).split())[:200]}") from None
    inputs = sess.get_inputs()
    if len(inputs) != 1:
        raise ControllerError(f"{path}: the graph has {len(inputs)} inputs; a policy has one (the observation)")
    outs = [o.name for o in sess.get_outputs()]
    if isinstance(output, int) and not 0 <= output < len(outs) or isinstance(output, str) and output not in outs:
        raise ControllerError(f"controller.options.output: no output {output!r} (outputs: {', '.join(outs)})")
    out_name = outs[output] if isinstance(output, int) else output
    in_name = inputs[0].name
    dtype = np.float64 if "double" in inputs[0].type else np.float32

    def forward(obs: np.ndarray) -> np.ndarray:
        return np.asarray(sess.run([out_name], {in_name: np.asarray(obs, dtype=dtype)})[0], dtype=float)

    try:
        program: Program | None = from_onnx(path, out_name)
    except NotAnMLP:
        program = None  # onnxruntime flies it, in the batched Python loop
    # squashed: the output is in [-1, 1] and unscaled to the action space [-1, 1]: the identity.
    del squashed
    return forward, program


def _load_torchscript(path: Path):
    try:
        import torch
    except ImportError:
        raise ControllerError(f"{path}: a torchscript: policy needs torch") from None
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except Exception as exc:
        raise ControllerError(f"{path}: torch.jit.load failed: {' '.join(str(exc).split())[:200]}") from None
    module.eval()

    def forward(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.as_tensor(np.asarray(obs, dtype=np.float32))).double().numpy()

    return forward


def vecnormalize_path(policy_file: str | Path) -> Path:
    """Where an SB3 policy's ``VecNormalize`` statistics live: ``FILE.vecnormalize.pkl`` beside ``FILE.zip``."""
    p = Path(policy_file)
    return p.with_name(p.stem + ".vecnormalize.pkl")


def _load_sb3(path: Path, algorithm: str, contract: PolicyContract):
    try:
        import stable_baselines3 as sb3
        import torch
    except ImportError:
        raise ControllerError(f"{path}: a policy: (SB3) file needs stable-baselines3 and torch") from None
    algos: dict[str, Any] = {"PPO": sb3.PPO, "A2C": sb3.A2C, "SAC": sb3.SAC, "TD3": sb3.TD3, "DDPG": sb3.DDPG}
    if algorithm not in algos:
        raise ControllerError(f"controller.options.algorithm: unknown {algorithm!r} (one of {', '.join(algos)})")
    try:
        model = algos[algorithm].load(str(path), device="cpu")
    except Exception as exc:
        raise ControllerError(f"{path}: stable-baselines3 cannot load it: {' '.join(str(exc).split())[:200]}") from None
    shape = getattr(model.observation_space, "shape", None)
    if shape != (contract.observation_size,):
        raise ContractError(
            f"{path}: observation_size: the policy's observation space is {shape}, the contract's is "
            f"({contract.observation_size},)"
        )
    norm = None
    stats = vecnormalize_path(path)
    if stats.is_file():
        import pickle

        with stats.open("rb") as fh:
            norm = pickle.load(fh)  # a VecNormalize without its environment (VecNormalize.save)
        norm.training = False
        norm.norm_reward = False

    def forward(obs: np.ndarray) -> np.ndarray:
        x = norm.normalize_obs(obs) if norm is not None and norm.norm_obs else obs
        a, _ = model.predict(np.asarray(x, dtype=np.float32), deterministic=True)
        return np.asarray(a, dtype=float)

    program = None
    try:
        program = _sb3_program(model.policy, norm, torch)
    except NotAnMLP:
        program = None
    return forward, program


def _sb3_program(policy, norm, torch) -> Program:
    """The program of an SB3 actor (FlattenExtractor, the policy net of Linear and tanh/ReLU, the
    action net), behind the VecNormalize normalisation, then SB3's float32 cast."""
    layers: list[tuple] = []
    n_in = int(np.prod(policy.observation_space.shape))
    if norm is not None and norm.norm_obs:
        rms = norm.obs_rms
        layers += [
            ("sub", np.asarray(rms.mean, float)),
            ("div", np.sqrt(np.asarray(rms.var, float) + norm.epsilon)),
            ("clip", -float(norm.clip_obs), float(norm.clip_obs)),
        ]
    layers.append(("cast32",))
    extractor = getattr(policy, "features_extractor", None)
    if type(extractor).__name__ != "FlattenExtractor":
        raise NotAnMLP(f"features extractor {type(extractor).__name__}")
    mlp = getattr(getattr(policy, "mlp_extractor", None), "policy_net", None)
    head = getattr(policy, "action_net", None)
    if mlp is None or head is None:
        raise NotAnMLP("not an actor-critic MLP policy")
    for module in [*list(mlp), head]:
        kind = type(module).__name__
        if kind == "Linear":
            b = None if module.bias is None else module.bias.detach().double().numpy()
            layers.append(("dense", module.weight.detach().double().numpy(), b))
        elif kind in ("Tanh", "ReLU"):
            layers.append((kind.lower(),))
        else:
            raise NotAnMLP(f"layer {kind}")
    if getattr(policy, "squash_output", False):
        layers.append(("tanh",))
    del torch
    return from_layers(n_in, layers)


# ---- checks against the environment flown ---------------------------------------------------------


def find_policy(controller) -> PolicyController | None:
    """The :class:`PolicyController` inside ``controller`` (through CheckedController /
    SingleFromBatched wrappers), or None."""
    c = controller
    for _ in range(8):
        if isinstance(c, PolicyController):
            return c
        c = getattr(c, "inner", None)
        if c is None:
            return None
    return None


def check_flown(controller, scenario) -> None:
    """Refuse (one line naming the field) a policy whose contract is not the scenario's: its control
    rate (1 / the scenario's control_dt) and vehicle (the ``[vehicle]``'s name); nothing for other
    controllers."""
    policy = find_policy(controller)
    if policy is None:
        return
    dt = float(scenario.dt)
    every = scenario.realism.control_every(dt) if getattr(scenario, "realism", None) is not None else 1
    env = policy.contract.with_changes(control_rate=1.0 / (every * dt), vehicle=scenario.vehicle.params.name)
    policy.contract.check(env, where=policy.contract_source)
