"""N lanes of an environment on the stepping engine: seeding, the contract's observations and
actions, reward, termination and the verify signals, one code path for one lane and for N.

:class:`Lanes` drives a :class:`~quadfl.sim.run.simulator.Simulator` (one lane, ``n=1``) or a
:class:`~quadfl.sim.run.simulator.BatchSimulator` (N lanes). All arithmetic is on (N, ...) arrays written
element by element, so lane k of N equals one lane given lane k's seed, bit for bit.

Seeding: lane k's generator is ``numpy.random.default_rng(seed_k)``; a reset with seed s gives lane
k the seed s + k (a reset without one draws each reset lane's next seed from its generator). From
its generator, in this order, a lane draws: the plant and realism values of the domain
randomisation (only when the whole environment is reset: the simulator is rebuilt), the initial
state's values (every episode) and the seed of its noise, gust and sensor streams (every episode).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadfl.control.contract import observe
from quadfl.gym.reward import tracking_reward
from quadfl.gym.setup import EnvConfig, draw
from quadfl.model.state import QuadState
from quadfl.sim.engine import kernels as K
from quadfl.verify.signals import compute_signals

__all__ = ["Lanes"]

_FIELDS = ("position", "velocity", "attitude", "attitude_rate")


class Lanes:
    """N lanes of one :class:`~quadfl.gym.setup.EnvConfig`; ``single`` drives a Simulator (N = 1)."""

    def __init__(self, config: EnvConfig, n: int, single: bool):
        self.cfg = config
        self.n = int(n)
        self.single = bool(single)
        sc = config.scenario
        self.contract = config.contract
        self.amap = config.action_map
        self.horizon = config.horizon
        self.every = sc.realism.control_every(sc.dt)
        self.dt = sc.dt
        self.control_dt = self.every * sc.dt
        grid = np.arange(sc.n_steps + 1) * sc.dt
        ref = sc.reference.sample(grid)
        self._ref_p = np.ascontiguousarray(ref.position[:, 0])  # p_r (n + 1, 3) [m]
        self._ref_v = np.ascontiguousarray(ref.position[:, 1])  # p_r' (n + 1, 3) [m/s]
        self._ref_yaw = np.ascontiguousarray(ref.yaw[:, 0])
        self.obs_size = config.contract.observation_size
        self.rngs = [np.random.default_rng() for _ in range(self.n)]
        self.count = np.zeros(self.n, dtype=np.int64)  # control steps of each lane's episode
        self.prev = np.zeros((self.n, 4))
        self.sat_time = np.zeros(self.n)
        self.forces = np.zeros((self.n, 4))
        self.sat = np.zeros(self.n, dtype=bool)
        self.sim: Any = None
        self._values: dict[str, np.ndarray] = {}
        self.base_initial = {f: np.asarray(getattr(sc.initial, f), dtype=float) for f in _FIELDS}
        self.state: QuadState | None = None

    # -- building and resetting ------------------------------------------------------------------

    def _build(self) -> None:
        """(Re)build the simulator with each lane's plant and realism draw."""
        from quadfl.sim.run.simulator import BatchSimulator, Simulator

        if self.sim is not None:
            self.sim.close()
        sc, cfg = self.cfg.scenario, self.cfg
        if self.single:
            if self._values:
                from quadfl.sim.run.batch.overrides import case, check_overrides

                ov = check_overrides(self._values, 1, key="randomize.", dt=sc.dt)
                lane_sc, plant = case(sc, ov, 0)
                self.sim = Simulator(lane_sc, cfg.engine, plant_params=plant)
            else:
                self.sim = Simulator(sc, cfg.engine)
        else:
            self.sim = BatchSimulator(sc, self.n, dict(self._values), cfg.engine, nthread=cfg.nthread)

    def seed_lanes(self, idx: np.ndarray, seed: int | None) -> None:
        """New generators for lanes ``idx``: seed + k for lane k, else each one's next draw."""
        for k in idx.tolist():
            if seed is not None:
                s = int(seed) + k
            else:
                s = int(self.rngs[k].integers(0, 2**63 - 1))
            self.rngs[k] = np.random.default_rng(s)

    def reset_all(self, seed: int | None) -> np.ndarray:
        """Reset every lane (the simulator rebuilt where the plant is randomised); the observations (N, D)."""
        idx = np.arange(self.n)
        if seed is not None:
            self.seed_lanes(idx, seed)
        if self.cfg.vary_plant:
            self._values = draw(self.cfg.vary_plant, self.rngs)
            self._build()
        elif self.sim is None:
            self._build()
        return self.reset_lanes(idx)

    def reset_lanes(self, idx: np.ndarray) -> np.ndarray:
        """Start a new episode on lanes ``idx`` (initial-state draw, stream seeds); all observations (N, D)."""
        m = len(idx)
        init = {f: np.broadcast_to(v, (m, 3)).copy() for f, v in self.base_initial.items()}
        if self.cfg.vary_initial:
            rngs = [self.rngs[k] for k in idx.tolist()]
            vals = draw(self.cfg.vary_initial, rngs)
            for name, v in vals.items():
                _, f, a = name.split(".")
                init[f][:, "xyz".index(a) if f in ("position", "velocity") else ("phi", "theta", "psi").index(a)] = v
        seeds = np.array([int(self.rngs[k].integers(0, 2**31 - 1)) for k in idx.tolist()], dtype=np.int64)
        initial = QuadState(*(init[f] for f in _FIELDS))
        if self.single:
            one = QuadState(*(init[f][0] for f in _FIELDS))
            st = self.sim.reset(int(seeds[0]), initial=one)
            self.state = _batched(st)
        else:
            self.state = self.sim.reset(idx, seeds, initial=initial)
        self.count[idx] = 0
        self.prev[idx] = 0.0
        self.sat_time[idx] = 0.0
        self.forces[idx] = self.amap.hover_forces
        self.sat[idx] = False
        return self.observations()

    # -- reading ---------------------------------------------------------------------------------

    def _k(self) -> np.ndarray:
        """Each lane's physics step index (N,)."""
        if self.single:
            return np.array([min(self.sim._k, self.sim.n)])
        return np.minimum(self.sim._ks, self.sim.steps)

    def observations(self) -> np.ndarray:
        """(N, D) float32 of the contract's layout, from what the controller reads (the estimate where there is one)."""
        st = self.state
        assert st is not None
        k = self._k()
        att = st.rotation if self.contract.attitude == "rotation" else st.quaternion
        return observe(
            st.position,
            st.velocity,
            att,
            st.body_rate,
            self._ref_p[k],
            self._ref_v[k],
            self.prev,
            encoding=self.contract.attitude,
        )

    def _truth(self) -> np.ndarray:
        """The true state vectors (N, STATE_SIZE) of the last read-out (not the measurement)."""
        wk = self.sim._wk
        if self.single:
            return wk[None, K.W_TRUE : K.W_TRUE + K.STATE_SIZE]
        return wk[:, K.W_TRUE : K.W_TRUE + K.STATE_SIZE]

    def signals(self) -> dict[str, np.ndarray]:
        """The verify signals (N,) of the true state and the last command (:mod:`quadfl.verify.signals`)."""
        s = self._truth()
        k = self._k()
        wk = self.sim._wk
        applied = wk[None, K.W_FAPP : K.W_FAPP + 4] if self.single else wk[:, K.W_FAPP : K.W_FAPP + 4]
        arrays = {
            "t": k * self.dt,
            "position": s[:, K.S_P : K.S_P + 3],
            "velocity": s[:, K.S_V : K.S_V + 3],
            "attitude": s[:, K.S_A : K.S_A + 3],
            "attitude_rate": s[:, K.S_AD : K.S_AD + 3],
            "body_rate": s[:, K.S_W : K.S_W + 3],
            "ref_position": self._ref_p[k],
            "ref_yaw": self._ref_yaw[k],
            "rotor_forces": self.forces,
            "applied_forces": applied,
            "thrust": self._thrust(),
        }
        out = compute_signals(arrays, self.control_dt, (*self.cfg.info_signals, "e_p", "omega"))
        out["saturated"] = self.sat.astype(float)
        out["sat_time"] = self.sat_time.copy()
        return out

    def _thrust(self) -> np.ndarray:
        """u = B[0] f (N,) [N] of the last commanded forces (eq. 1), element by element."""
        B0, f = self.amap.mixer[0], self.forces
        return B0[0] * f[:, 0] + B0[1] * f[:, 1] + B0[2] * f[:, 2] + B0[3] * f[:, 3]

    # -- stepping --------------------------------------------------------------------------------

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Fly actions (N, 4) over one control period on every lane (ended lanes' ignored by the
        simulator); (observations, rewards, terminated, truncated, signals), each (N, ...)."""
        a = np.asarray(action, dtype=float)
        if a.shape != (self.n, 4):
            a = a.reshape(self.n, 4)
        a = np.clip(a, -1.0, 1.0)
        st = self.state
        assert st is not None
        forces, sat = self.amap.forces(a, st.body_rate)
        if self.single:
            self.state = _batched(self.sim.step(forces[0]))
            failed = np.array([self.sim.terminated])
            plant_sat = self.sim._wk[K.W_SAT] != 0.0
        else:
            self.state = self.sim.step(forces)
            failed = self.sim.terminated.copy()
            plant_sat = self.sim._wk[:, K.W_SAT] != 0.0
        self.forces = forces
        self.sat = sat | plant_sat
        self.sat_time = self.sat_time + self.sat * self.control_dt
        self.count += 1
        self.prev = a
        sig = self.signals()
        s = self._truth()
        singular = np.abs(s[:, K.S_TRIG + 3]) < K.SINGULAR_TOLERANCE
        with np.errstate(invalid="ignore"):
            lost = ~(sig["e_p"] <= self.cfg.lost_track)  # NaN counts as lost
        terminated = failed | singular | lost
        truncated = (self.count >= self.horizon) & ~terminated
        obs = self.observations()
        if self.cfg.reward is None:
            reward = tracking_reward(sig, a, obs, terminated)
        else:
            reward = np.broadcast_to(np.asarray(self.cfg.reward(sig, a, obs), dtype=float), (self.n,)).copy()
        sig["lost_track"] = lost
        sig["singular"] = singular
        sig["diverged"] = failed
        return obs, reward, terminated, truncated, sig

    def messages(self) -> list[str]:
        """Each lane's failure message ("" where none)."""
        if self.single:
            return [self.sim.message if self.sim.terminated else ""]
        return self.sim.messages()

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()


def _batched(st: QuadState) -> QuadState:
    """A single state's fields with a leading axis of 1 (views)."""
    out = object.__new__(QuadState)
    out.__dict__.update(
        position=st.position[None],
        velocity=st.velocity[None],
        attitude=st.attitude[None],
        attitude_rate=st.attitude_rate[None],
        rotation=st.rotation[None],
        quaternion=st.quaternion[None],
        body_rate=st.body_rate[None],
    )
    return out
