"""The actuation delay (``Uncertainty.delay``): the command of step ``k`` is applied over period ``k + d``.

The reference is the undelayed environment itself: a delay draws nothing (no plant, no extra estimate draw), so
with the same seed a delay-``d`` environment fed ``a_0, a_1, ...`` must be, bit for bit, the delay-0 environment
fed ``d`` zero commands first (the queue's default at a reset), then ``a_0, a_1, ...``: the same plant, the same
estimate draws, the same heading to rotate each applied command with. Then: the native vector env against N
single envs (hold, autoreset, the parallel kernel), the reset option ``pending``, the validation, the shields'
commands in flight, the falsification harness's row copy, and delay 0 unchanged.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from shields import Shield, ShieldWrapper
from shields.vector import ShieldedVectorEnv
from slider_gym import kernels, station
from slider_gym.config import MAX_DELAY, SliderConfig, Uncertainty
from slider_gym.env import SliderDockEnv

import test_vector_env  # its bitwise comparison (pytest puts tests/ on the path)

UNC = {"gain_ratio": (0.94, 1.06), "mass_ratio": (0.96, 1.04), "inertia_ratio": (0.96, 1.04), "force": 0.08,
       "torque": 0.004, "position_error": 4e-4, "heading_error": 4e-4, "velocity_error": 8e-4,
       "yaw_rate_error": 8e-4}
CONFIGS = {"exact": {}, "uncertain-circle": {"uncertainty": UNC, "station_motion": "circle"},
           "rk4-random-station": {"integrator": "rk4", "station_motion": "random", "station_speed": 0.02,
                                  "uncertainty": {"position_error": 1e-3, "heading_error": 2e-3}}}
STEPS = 160


def _config(delay: int, **config) -> SliderConfig:
    un = dict(config.pop("uncertainty", {}))
    return SliderConfig(uncertainty=Uncertainty(**un, delay=delay), **config)


def _actions(n: int, seed: int = 0) -> list[np.ndarray]:
    """Random commands, some beyond U (clipped when applied), every third in float32, with yaw (so the heading the
    applied command is rotated with changes within the delay)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(n):
        a = rng.uniform(-0.7, 0.7, 3)
        out.append(a.astype(np.float32) if t % 3 == 0 else a)
    return out


def _bits(x) -> bytes:
    return np.ascontiguousarray(x).tobytes()


def _step_record(result) -> tuple:
    obs, reward, terminated, truncated, info = result
    return (_bits(obs), reward, terminated, truncated, _bits(info["state"]), _bits(info["estimate"]),
            _bits(info["port"]), _bits(info["h"]), _bits(info["applied_action"]), info["action_clipped"],
            info["cost"], info["collided"])


# ---------------------------------------------------------------------------- (a) the single env
@pytest.mark.parametrize("delay", [1, 2, MAX_DELAY])
@pytest.mark.parametrize("name", list(CONFIGS))
def test_a_delayed_env_is_the_undelayed_env_fed_zeros_first_bit_for_bit(name, delay):
    delayed = gym.make("SliderDock-v0", config=_config(delay, **CONFIGS[name]))
    plain = gym.make("SliderDock-v0", config=_config(0, **CONFIGS[name]))
    got, want = delayed.reset(seed=3), plain.reset(seed=3)
    assert _bits(got[0]) == _bits(want[0]) and _bits(got[1]["estimate"]) == _bits(want[1]["estimate"])
    np.testing.assert_array_equal(delayed.unwrapped.pending, np.zeros((delay, 3)))
    acts = _actions(STEPS)
    fed = [np.zeros(3)] * delay + acts
    moved = clipped = 0
    for k in range(STEPS):
        a = delayed.step(acts[k])
        b = plain.step(fed[k])
        assert _step_record(a) == _step_record(b), (name, delay, k)
        # in flight: the last d commands chosen (as commanded: float64 of what was given), oldest first
        queue = np.array(fed[k + 1:k + 1 + delay], dtype=np.float64)
        np.testing.assert_array_equal(delayed.unwrapped.pending, queue)
        moved += k >= delay and not np.array_equal(a[4]["applied_action"], np.clip(acts[k], -0.5, 0.5))
        clipped += bool(a[4]["action_clipped"])
        if a[2] or a[3]:
            break
    assert k > 50  # long enough to mean something
    assert moved > 0 and clipped > 0  # the applied command is not this step's, and clipping happened when applied


def test_the_delay_changes_the_trajectory():
    """The comparison above can fail: the delayed env fed a_k is not the undelayed env fed a_k."""
    delayed = gym.make("SliderDock-v0", config=_config(2))
    plain = gym.make("SliderDock-v0", config=_config(0))
    delayed.reset(seed=3)
    plain.reset(seed=3)
    acts = _actions(20)
    for a in acts:
        x, y = delayed.step(a)[4]["state"], plain.step(a)[4]["state"]
    assert not np.array_equal(x, y)
    # the first two periods of the delayed env apply the reset's zeros: from rest it has not moved
    fresh = gym.make("SliderDock-v0", config=_config(2))
    _, info0 = fresh.reset(seed=3)
    for a in acts[:2]:
        _, _, _, _, info = fresh.step(a)
        np.testing.assert_array_equal(info["applied_action"], np.zeros(3))
    np.testing.assert_array_equal(info["state"], info0["state"])


# ---------------------------------------------------------------------------- (b) the native vector env
_same = test_vector_env._same  # bit for bit, NaN equal to NaN


N = 3


@pytest.mark.parametrize("hold, mode", [(1, "NextStep"), (3, "SameStep")])
@pytest.mark.parametrize("name", ["exact", "uncertain-circle"])
def test_the_vector_env_with_a_delay_is_n_single_envs_bit_for_bit(name, hold, mode):
    from slider_gym.wrappers import RepeatActionCost

    cfg = _config(2, **CONFIGS[name])
    native = gym.make_vec("SliderDock-v0", num_envs=N, hold=hold, autoreset_mode=mode, max_episode_steps=40,
                          config=cfg)
    wrappers = [lambda e: RepeatActionCost(e, hold)] if hold > 1 else []
    sync = gym.make_vec("SliderDock-v0", num_envs=N, vectorization_mode="sync", max_episode_steps=40,
                        vector_kwargs={"autoreset_mode": mode}, wrappers=wrappers, config=cfg)
    pend = np.arange(N * 2 * 3, dtype=np.float64).reshape(N, 2, 3) * 0.02 - 0.3
    _same(native.reset(seed=5), sync.reset(seed=5))
    mask = np.array([True, False, True])
    _same(native.reset(options={"pending": pend[0], "reset_mask": mask}),
          sync.reset(options={"pending": pend[0], "reset_mask": mask}))
    singles = sync.unwrapped.envs
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(120 // hold):
        a = rng.uniform(-0.6, 0.6, (N, 3))
        got, want = native.step(a), sync.step(a)
        _same(got, want, (t,))
        np.testing.assert_array_equal(native.unwrapped.pending,
                                      np.stack([e.unwrapped.pending for e in singles]), err_msg=str(t))
        ends += int((got[2] | got[3]).sum())
    assert ends >= N  # truncations: the autoreset's queue (zeros) was compared too


def test_the_vector_env_with_a_delay_is_the_undelayed_one_fed_zeros_first():
    cfg = CONFIGS["uncertain-circle"]
    delayed = gym.make_vec("SliderDock-v0", num_envs=4, config=_config(3, **cfg), max_episode_steps=None)
    plain = gym.make_vec("SliderDock-v0", num_envs=4, config=_config(0, **cfg), max_episode_steps=None)
    delayed.reset(seed=8)
    plain.reset(seed=8)
    rng = np.random.default_rng(4)
    acts = [rng.uniform(-0.7, 0.7, (4, 3)) for _ in range(100)]
    fed = [np.zeros((4, 3))] * 3 + acts
    for k in range(100):
        a, b = delayed.step(acts[k]), plain.step(fed[k])
        _same(a, b, (k,))
        assert not (a[2] | a[3]).any()
    np.testing.assert_array_equal(delayed.unwrapped.pending, np.stack(acts[-3:], axis=1))


def test_the_parallel_kernel_equals_the_serial_one_with_a_delay():
    runs = []
    for parallel in (False, True):
        env = gym.make_vec("SliderDock-v0", num_envs=40, hold=2, parallel=parallel, config=_config(4, uncertainty=UNC),
                           max_episode_steps=30)
        env.reset(seed=2)
        rng = np.random.default_rng(0)
        hs = []
        for _ in range(40):
            obs, rew, term, trunc, info = env.step(rng.uniform(-0.6, 0.6, (40, 3)))
            hs.append(b"".join(map(_bits, (obs, rew, term, trunc, info["state"], env.unwrapped.pending))))
        assert env.unwrapped.parallel is parallel
        runs.append(hs)
    assert runs[0] == runs[1]


# ---------------------------------------------------------------------------- (c) validation
@pytest.mark.parametrize("bad", [True, 1.0, 2.5, -1, MAX_DELAY + 1, "1", None, np.float64(1.0)])
def test_a_bad_delay_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match=r"delay.*" + __import__("re").escape(repr(bad))):
        Uncertainty(delay=bad)
    with pytest.raises(ValueError, match="delay"):
        SliderConfig(uncertainty={"delay": bad})


def test_the_delay_is_a_declared_difference_that_round_trips():
    for d in range(MAX_DELAY + 1):
        un = Uncertainty(delay=np.int64(d))
        assert type(un.delay) is int and un.delay == d
        assert un.exact is (d == 0) and un.plant_and_estimate_exact and not un.noisy
        cfg = SliderConfig(uncertainty=un)
        assert SliderConfig.from_dict(cfg.to_dict()) == cfg
        assert SliderConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
        assert kernels.task_params(cfg)[kernels.T_DELAY] == d and kernels.task_params(cfg).shape == (kernels.N_TASK,)
    assert not Uncertainty(delay=1, force=0.01).plant_and_estimate_exact
    # a config file written before the field exists reads as no delay
    old = SliderConfig().to_dict()
    del old["uncertainty"]["delay"]
    assert SliderConfig.from_dict(old).uncertainty.delay == 0


def test_the_config_file_carries_the_delay(tmp_path):
    cfg = _config(3, station_motion="circle")
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cfg.to_dict()))
    assert SliderConfig.from_file(path) == cfg


def test_the_shields_keep_the_plants_commands_in_flight_and_project_at_the_prediction():
    """ShieldWrapper on a delayed env: its commands in flight are the env's at every step, each command is
    applied ``d`` steps after the shield chose it, and the shield's answer is the undelayed shield's at the
    prediction through them. ShieldedVectorEnv does the same, bit for bit."""
    d = 2
    cfg = _config(d)
    env = ShieldWrapper(gym.make("SliderDock-v0", config=cfg))
    plain = Shield(SliderConfig())
    env.reset(seed=3)
    base = env.unwrapped
    chosen, vec_states = [], []
    for t, a in enumerate(_actions(60, seed=5)):
        at = env.shield.predict(base.estimate, env.pending)
        np.testing.assert_array_equal(env.pending, base.pending)
        memory = env.memory
        _, _, term, trunc, info = env.step(np.asarray(a, dtype=np.float64))
        ref = plain.project(at, np.asarray(a, dtype=np.float64), theta_v="auto", memory=memory)
        np.testing.assert_array_equal(info["shield_u"], ref.u)
        chosen.append(info["shield_u"].copy())
        expected = chosen[t - d] if t >= d else np.zeros(3)
        np.testing.assert_array_equal(info["applied_action"], np.clip(expected, -0.5, 0.5))
        vec_states.append(info["state"].copy())
        assert not (term or trunc)
    venv = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=1, config=cfg))
    venv.reset(seed=3)
    for t, a in enumerate(_actions(60, seed=5)):
        _, _, _, _, info = venv.step(np.asarray(a, dtype=np.float64)[None, :])
        np.testing.assert_array_equal(info["state"][0], vec_states[t])
    with pytest.raises(ValueError, match="delay"):
        Shield(cfg, backend="cvxpy")
    # the reset option's commands in flight are the shields' too
    given = np.array([[-0.1, 0.05, 0.0], [0.2, 0.0, -0.1]])
    env.reset(seed=4, options={"pending": given})
    np.testing.assert_array_equal(env.pending, given)
    venv.reset(seed=4, options={"pending": given})
    np.testing.assert_array_equal(venv.pending[0, :d], given)


# ---------------------------------------------------------------------------- (d) the reset option 'pending'
def test_the_reset_option_pending_is_applied_first_in_order():
    delay = 3
    env = SliderDockEnv(config=_config(delay, uncertainty=UNC))
    plain = SliderDockEnv(config=_config(0, uncertainty=UNC))
    p = np.array([[0.3, -0.2, 0.1], [0.9, 0.0, -0.4], [-0.1, 0.45, 0.7]])  # beyond U in places: clipped when applied
    env.reset(seed=11, options={"pending": p.tolist()})
    plain.reset(seed=11)
    np.testing.assert_array_equal(env.pending, p)
    pending = env.pending
    pending[:] = 7.0  # a copy
    np.testing.assert_array_equal(env.pending, p)
    acts = _actions(30, seed=2)
    fed = list(p) + acts
    for k in range(30):
        a, b = env.step(acts[k]), plain.step(fed[k])
        assert _step_record(a) == _step_record(b), k
        if k < delay:
            np.testing.assert_array_equal(a[4]["applied_action"], np.clip(p[k], -0.5, 0.5))
            assert a[4]["action_clipped"] == bool(np.any(np.abs(p[k]) > 0.5))
    # a reset without the option: zeros again (the platform is told to stop)
    env.reset()
    np.testing.assert_array_equal(env.pending, np.zeros((delay, 3)))


def test_the_vector_reset_option_pending_per_environment_and_for_all():
    env = gym.make_vec("SliderDock-v0", num_envs=3, config=_config(2))
    per_env = np.random.default_rng(0).uniform(-0.4, 0.4, (3, 2, 3))
    env.reset(seed=0, options={"pending": per_env})
    np.testing.assert_array_equal(env.unwrapped.pending, per_env)
    env.reset(seed=0, options={"pending": per_env[1]})
    np.testing.assert_array_equal(env.unwrapped.pending, np.stack([per_env[1]] * 3))
    env.reset(seed=0, options={"pending": per_env[2], "reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(env.unwrapped.pending, np.stack([per_env[1], per_env[2], per_env[1]]))
    env.reset(seed=0)
    np.testing.assert_array_equal(env.unwrapped.pending, np.zeros((3, 2, 3)))
    for a in per_env[0]:
        _, _, _, _, info = env.step(np.tile(a, (3, 1)))
    np.testing.assert_array_equal(env.unwrapped.pending, np.stack([per_env[0]] * 3))


@pytest.mark.parametrize("bad, match", [(np.zeros((3, 3)), r"shape \(2, 3\).*got shape \(3, 3\)"),
                                        (np.zeros(3), r"shape \(2, 3\)"),
                                        ([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]], "finite"),
                                        ([[0.0, np.inf, 0.0], [0.0, 0.0, 0.0]], "finite"),
                                        ([["a", "b", "c"], ["d", "e", "f"]], "real numbers"),
                                        ([[True, False, True]] * 2, "real numbers")])
def test_a_bad_pending_option_is_refused_naming_it(bad, match):
    env = SliderDockEnv(config=_config(2))
    env.reset(seed=0, options={"pending": [[0.1, 0.2, 0.3], [0.0, 0.0, 0.1]]})
    before = env.pending
    with pytest.raises(ValueError, match="'pending'.*" + match):
        env.reset(seed=0, options={"pending": bad})
    np.testing.assert_array_equal(env.pending, before)  # refused before anything changed
    venv = gym.make_vec("SliderDock-v0", num_envs=2, config=_config(2))
    with pytest.raises(ValueError, match="'pending'"):
        venv.reset(seed=0, options={"pending": bad})
    with pytest.raises(ValueError, match="one per environment"):
        venv.reset(seed=0, options={"pending": np.zeros((3, 2, 3))})
    with pytest.raises(ValueError, match="'pending'"):  # one bad queue among good ones
        venv.reset(seed=0, options={"pending": np.stack([np.zeros((2, 3)), np.full((2, 3), np.nan)])})


# ---------------------------------------------------------------------------- (e) delay 0, and the harness
def test_without_a_delay_nothing_is_queued_and_this_step_is_applied():
    env = SliderDockEnv(config=_config(0))
    env.reset(seed=0, options={"pending": np.zeros((0, 3))})
    assert env.pending.shape == (0, 3)
    with pytest.raises(ValueError, match=r"shape \(0, 3\)"):
        env.reset(seed=0, options={"pending": np.zeros((1, 3))})
    env.reset(seed=0)
    for a in _actions(20):
        _, _, _, _, info = env.step(a)
        np.testing.assert_array_equal(info["applied_action"], np.clip(np.asarray(a, np.float64), -0.5, 0.5))
    assert not env._rows.pending.any()  # the queue's buffer is never written without a delay


def test_the_harness_copies_the_commands_in_flight_with_a_row():
    from experiments import falsification as fz

    def row(fill):
        return kernels.Envs(np.full((1, 6), fill), np.full((1, 6), fill), np.zeros((1, kernels.N_PLANT)),
                            np.zeros((1, station.N_TRAJ)), np.full((1, 6), fill), np.zeros((1, 4), np.uint64),
                            np.full(1, int(fill), np.int64), np.full((1, MAX_DELAY, 3), fill))

    src, dst = row(3.0), row(0.0)
    src.pending[0] = np.arange(MAX_DELAY * 3).reshape(MAX_DELAY, 3)
    fz._copy_row(src, dst)
    np.testing.assert_array_equal(dst.pending, src.pending)
    np.testing.assert_array_equal(dst.states, src.states)


def test_the_harness_runs_a_delayed_plant():
    """The falsification harness plays a delayed plant against a shield told no delay (``shield_config``) and
    against one told the delay: the episodes run, their traces differ from the undelayed plant's, and they are
    reproducible; a shield told another delay than the plant's is refused."""
    from experiments import falsification as fz

    def trace(delay):
        case = fz.Case(name="d", config=_config(delay), shield_config=_config(0), start_config=_config(0), episodes=2,
                       steps=30, seed=1)
        return fz.trace_episode(case, 0)

    t0, t2 = trace(0), trace(2)
    assert np.all(np.isfinite(t2)) and not np.array_equal(t0[:, :6], t2[:, :6])
    assert np.array_equal(t0[0, :6], t2[0, :6])  # the same start
    assert np.array_equal(trace(2), t2)
    told = fz.trace_episode(fz.Case(name="d", config=_config(2), episodes=2, steps=30, seed=1), 0)
    assert np.all(np.isfinite(told)) and not np.array_equal(told[:, :6], t2[:, :6])
    with pytest.raises(ValueError, match="delay"):
        fz.trace_episode(fz.Case(name="d", config=_config(2), shield_config=_config(1), episodes=2, steps=30,
                                 seed=1), 0)
