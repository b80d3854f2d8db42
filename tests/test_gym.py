"""quadfl.gym: Gymnasium's (and SB3's) environment checkers for every action mode, seeding, the vector
environment's lanes against single environments, termination and truncation, the estimator's
observations, domain randomisation, waypoint tracking and the contract's refusal.

Short episodes (0.05 .. 0.3 s at 100 Hz) keep the file within a few seconds; the comparisons
between a vector lane and a single environment are exact (the same arithmetic, element by element).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="gymnasium is not installed (pip install 'quadfl[test]')")

import quadfl.gym  # noqa: E402,F401  (registers the ids)
from quadfl.control.contract import ContractError, PolicyContract  # noqa: E402
from quadfl.errors import ScenarioError  # noqa: E402

HAS_SB3 = importlib.util.find_spec("stable_baselines3") is not None and importlib.util.find_spec("torch") is not None
needs_sb3 = pytest.mark.skipif(not HAS_SB3, reason="stable-baselines3 and torch are not installed (quadfl[rl])")


@pytest.mark.parametrize("action", ["thrusts", "ctbr", "wrench"])
@pytest.mark.parametrize("attitude", ["rotation", "quaternion"])
def test_gymnasium_check_env(action, attitude):
    from gymnasium.utils.env_checker import check_env

    env = gym.make("quadfl/Track-v0", action=action, attitude=attitude, episode_length=0.3)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == ((22,) if attitude == "rotation" else (17,))


@needs_sb3
@pytest.mark.parametrize("action", ["thrusts", "ctbr", "wrench"])
def test_sb3_check_env(action):
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make("quadfl/Hover-v0", action=action, episode_length=0.3).unwrapped, warn=False)


def _run_single(seed, actions, **kw):
    """Observations and rewards of one environment given actions (T, 4), reset by hand after an episode ends
    (what the vector environment's next-step automatic reset does)."""
    env = gym.make("quadfl/Hover-v0", **kw)
    obs, _ = env.reset(seed=seed)
    out_o, out_r, ended = [], [], False
    for a in actions:
        if ended:
            obs, _ = env.reset()
            r, ended = 0.0, False
        else:
            obs, r, term, trunc, _ = env.step(a)
            ended = term or trunc
        out_o.append(obs)
        out_r.append(r)
    return np.array(out_o), np.array(out_r)


@pytest.mark.parametrize("action", ["thrusts", "ctbr"])
def test_vector_lane_equals_single_env(action):
    n, T, seed = 3, 14, 11
    kw = dict(action=action, episode_length=0.05, control_rate=100.0)  # 5 steps: two automatic resets
    venv = gym.make_vec("quadfl/Hover-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert type(venv.unwrapped).__name__ == "HoverVectorEnv"
    obs0, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.2, 0.2, (T, n, 4)).astype(np.float32)
    vo, vr = [], []
    for t in range(T):
        o, r, term, trunc, info = venv.step(actions[t])
        vo.append(o)
        vr.append(r)
    vo, vr = np.array(vo), np.array(vr)
    for k in range(n):
        env = gym.make("quadfl/Hover-v0", **kw)
        np.testing.assert_array_equal(env.reset(seed=seed + k)[0], obs0[k])
        so, sr = _run_single(seed + k, actions[:, k], **kw)
        np.testing.assert_array_equal(so, vo[:, k])
        np.testing.assert_array_equal(sr, vr[:, k])
    # Different seeds, different initial errors.
    assert not np.array_equal(obs0[0], obs0[1])


def test_truncation_at_the_horizon_and_info_signals():
    env = gym.make("quadfl/Hover-v0", randomize={}, episode_length=0.2, control_rate=50.0)
    obs, _ = env.reset(seed=0)
    expected = np.zeros(22, np.float32)
    expected[6:15] = np.eye(3).reshape(9)  # at rest on the target, level: R_WB = I
    np.testing.assert_array_equal(obs, expected)
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(4, np.float32))
        steps += 1
        if term or trunc:
            break
    assert (steps, term, trunc) == (10, False, True)  # 0.2 s at 50 Hz
    # Hover from rest on the target under the hover action: no error, no tilt, the hover thrust.
    assert info["t"] == pytest.approx(0.2)
    assert info["e_p"] < 1e-9 and info["tilt"] < 1e-9 and info["saturated"] == 0.0
    assert info["u"] == pytest.approx(2.0 * 9.81, rel=1e-12)
    assert r == pytest.approx(2.0, abs=1e-6)  # the alive bonus, nothing subtracted


def test_termination_lost_track_and_diverged():
    env = gym.make("quadfl/Hover-v0", randomize={}, episode_length=3.0, lost_track=0.5)
    env.reset(seed=0)
    # All rotors off: free fall, 0.5 m after sqrt(2 * 0.5 / 9.81) = 0.32 s.
    for _ in range(100):
        _, r, term, trunc, info = env.step(-np.ones(4, np.float32))
        if term:
            break
    assert term and info["lost_track"] and not info["diverged"]
    assert 0.31 <= info["t"] <= 0.34 and r < 0
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.full(4, np.nan, np.float32))
    assert term and info["diverged"] and "non-finite" in info["message"]
    venv = quadfl.gym.HoverVectorEnv(num_envs=2, randomize={}, episode_length=0.1, engine="analytic")
    venv.reset(seed=0)
    _, _, term, _, info = venv.step(np.array([[0.0] * 4, [np.nan] * 4], np.float32))
    assert term.tolist() == [False, True] and info["diverged"].tolist() == [False, True]
    assert info["message"][0] == "" and "non-finite" in info["message"][1]


def test_reward_callable_and_contract():
    seen = {}

    def reward(signals, action, obs):
        seen["keys"] = set(signals)
        return -signals["e_p"]

    env = gym.make("quadfl/Track-v0", scenario="suite-waypoints", reward=reward, episode_length=0.1, action="wrench")
    env.reset(seed=0)
    _, r, *_ = env.step(np.zeros(4, np.float32))
    assert r <= 0 and {"e_p", "tilt", "saturated", "sat_time"} <= seen["keys"]
    c = env.unwrapped.contract
    assert (c.action, c.control_rate, c.vehicle, c.attitude) == ("wrench", 100.0, "paper", "rotation")
    policy = PolicyContract(action="thrusts", control_rate=100.0, vehicle="paper")
    with pytest.raises(ContractError, match="policy contract mismatch: action: the policy's is 'thrusts'"):
        policy.check(c)


def test_track_follows_waypoints():
    env = gym.make("quadfl/Track-v0", scenario="suite-waypoints", engine="analytic", episode_length=1.0)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:6], np.zeros(6, np.float32))  # starts on the course, at rest
    sc = env.unwrapped.config.scenario
    for _ in range(50):  # 0.5 s holding the hover forces: the course moves away from the vehicle
        obs, *_, info = env.step(np.zeros(4, np.float32))
    ref = sc.reference.sample(np.array([0.5]))
    p = env.unwrapped._lanes.state.position[0]
    np.testing.assert_allclose(obs[:3], p - ref.position[0, 0], rtol=0, atol=1e-6)  # float32 of metres
    assert np.linalg.norm(ref.position[0, 0] - sc.initial.position) > 1e-3  # the course moved on
    assert info["e_p"] == pytest.approx(float(np.linalg.norm(obs[:3])), rel=1e-6)  # no noise: truth = reading


def test_estimator_observations():
    env = gym.make("quadfl/Track-v0", scenario="hummingbird-ekf", episode_length=0.2, engine="mujoco")
    env.reset(seed=3)
    for _ in range(10):
        obs, *_, info = env.step(np.zeros(4, np.float32))
    sim = env.unwrapped.simulator
    est = env.unwrapped._lanes.state.position[0]  # what the controller reads: the estimator's output
    from quadfl.sim.engine import kernels as K

    truth = sim._wk[K.W_TRUE + K.S_P : K.W_TRUE + K.S_P + 3]
    k = int(round(sim.t / sim.dt))
    ref = env.unwrapped._lanes._ref_p[k]
    np.testing.assert_allclose(obs[:3], est - ref, atol=1e-6)
    assert not np.allclose(est, truth, atol=1e-9)  # the estimate is not the truth
    assert info["e_p"] == pytest.approx(float(np.linalg.norm(truth - ref)), rel=1e-9)


def test_domain_randomisation_per_lane():
    vary = {"plant.mass": {"uniform": [1.5, 2.5]}}
    venv = quadfl.gym.HoverVectorEnv(num_envs=2, randomize=vary, episode_length=0.05, engine="analytic")
    venv.reset(seed=5)
    masses = venv.simulator.ov["plant.mass"]
    assert masses.shape == (2,) and masses[0] != masses[1] and 1.5 <= masses.min() <= masses.max() <= 2.5
    env = quadfl.gym.HoverEnv(randomize=vary, episode_length=0.05, engine="analytic")
    env.reset(seed=6)
    assert env.simulator.params.mass == masses[1]
    with pytest.raises(ScenarioError, match="randomize.realism.seed"):
        quadfl.gym.HoverEnv(randomize={"realism.seed": {"list": [1, 2]}})
    with pytest.raises(ScenarioError, match="vary.plant.mas: unknown parameter"):
        quadfl.gym.HoverEnv(randomize={"plant.mas": {"uniform": [1, 2]}})


def test_options_refused_in_one_line():
    for kw, match in [
        ({"action": "rpm"}, "action: unknown action mode 'rpm'"),
        ({"control_rate": 300.0}, "control_rate: control_dt"),
        ({"engine": "bullet"}, "engine: unknown engine"),
        ({"lost_track": -1}, "lost_track: expected a positive"),
        ({"info_signals": ["e_q"]}, "info_signals: unknown signal 'e_q'"),
    ]:
        with pytest.raises((ScenarioError, ContractError), match=match):
            gym.make("quadfl/Hover-v0", **kw)


@needs_sb3
def test_sb3_vec_env_same_step_reset():
    venv = quadfl.gym.make_sb3_vec_env("hover", num_envs=4, seed=2, episode_length=0.03, randomize={})
    obs = venv.reset()
    assert obs.shape == (4, 22)
    for _ in range(3):
        obs, rew, done, infos = venv.step(np.zeros((4, 4), np.float32))
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert infos[0]["terminal_observation"].shape == (22,) and "e_p" in infos[0]
    np.testing.assert_array_equal(obs[:, 18:], 0.0)  # the next episodes' first observations
