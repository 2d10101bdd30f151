"""Tests of the native vector environment (slider_gym.vector) and the shield on it (shields.vector).

The reference is Gymnasium's own: N single environments in ``gymnasium.make("SliderDock-v0")``'s
stack (time limit included), behind ``ShieldWrapper`` for the shielded one and ``RepeatAction``
for the hold, in a ``SyncVectorEnv`` with the same autoreset mode. With the same seeds and actions
every observation, reward, flag and info (keys, masks, dtypes, values) must be equal, bit for bit:
the exact model and a declared uncertainty (plant draws and a noisy estimate, drawn inside the
compiled loop), a fixed and a moving station (a circle, and seeded random paths drawn per episode),
with docking, collisions and truncations inside the run. Then: the autoreset
modes, the info layout, Gymnasium's checkers, the compiled generator against NumPy's, and the
prange kernels against the serial ones.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import (check_reset_options, check_reset_return_type, check_returned_data_not_reused,
                                         data_equivalence)
from gymnasium.utils.passive_env_checker import (check_action_space, check_obs, check_observation_space,
                                                 env_reset_passive_checker)
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, iterate

import slider_gym
from shields import ShieldWrapper
from shields.vector import SHIELD_KEYS, ShieldedVectorEnv
from slider_gym import pcg64
from slider_gym.vector import STEP_INFO_KEYS, SliderDockVectorEnv
from slider_gym.wrappers import RepeatActionCost

N = 3
STEPS = 150  # time limit of the comparisons: several truncations and autoresets in a run
UNC = {"gain_ratio": (0.94, 1.06), "mass_ratio": (0.96, 1.04), "inertia_ratio": (0.96, 1.04), "force": 0.08,
       "torque": 0.004, "position_error": 4e-4, "heading_error": 4e-4, "velocity_error": 8e-4,
       "yaw_rate_error": 8e-4}
NEAR_PORT = np.array([0.056, 0.0, math.pi, 0.0, 0.0, 0.0])  # in the funnel; (-0.02, 0, 0) docks it within 1 s
BEHIND = np.array([-3.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # behind the station; (0.5, 0, 0) collides in 0.4 s


def _same(x, y, path=()):
    """Equal in type, keys, dtype, shape and value, bit for bit (so NaN equals NaN)."""
    assert type(x) is type(y), (path, type(x), type(y))
    if isinstance(x, (tuple, list)):
        assert len(x) == len(y), path
        for i, (p, q) in enumerate(zip(x, y)):
            _same(p, q, path + (i,))
    elif isinstance(x, dict):
        assert x.keys() == y.keys(), (path, sorted(set(x) ^ set(y)))
        for k in x:
            _same(x[k], y[k], path + (k,))
    elif isinstance(x, np.ndarray):
        assert x.dtype == y.dtype and x.shape == y.shape, (path, x.dtype, y.dtype, x.shape, y.shape)
        if x.dtype == object:
            for i, (p, q) in enumerate(zip(x, y)):
                _same(p, q, path + (i,))
        elif x.tobytes() != y.tobytes():
            np.testing.assert_array_equal(x, y, err_msg=str(path))  # names the entries
            raise AssertionError((path, "differ in their bits", x, y))
    else:
        assert x == y or (x != x and y != y), (path, x, y)


def _pair(shield: bool, hold: int, mode: str, **config):
    """(native vector env, SyncVectorEnv of the single stacks), both with STEPS periods per episode."""
    native = gym.make_vec("SliderDock-v0", num_envs=N, hold=hold, autoreset_mode=mode, max_episode_steps=STEPS,
                          **config)
    if shield:
        native = ShieldedVectorEnv(native)
    # RepeatActionCost: RepeatAction that sums the cost over the hold, as the native hold does
    wrappers = ([ShieldWrapper] if shield else []) + ([lambda e: RepeatActionCost(e, hold)] if hold > 1 else [])
    sync = gym.make_vec("SliderDock-v0", num_envs=N, vectorization_mode="sync", max_episode_steps=STEPS,
                        vector_kwargs={"autoreset_mode": mode}, wrappers=wrappers, **config)
    return native, sync


def _actions(t: int, rng: np.random.Generator, port: np.ndarray) -> np.ndarray:
    """Env 0 creeps into the port (it docks), env 1 drives into the keep-out from behind (it collides
    unshielded), both relative to the port (``port`` (N, 6), the last info's: its velocity added), env 2
    acts at random; float32 and float64 in turn."""
    a = np.array([[-0.02, 0.0, 0.0], [0.5, 0.0, 0.0], rng.uniform(-0.6, 0.6, 3)])
    a[:2, :2] += port[:2, 2:4]
    return a.astype(np.float32) if t % 2 else a


def _start(env, seed):
    """Seeded reset, then env 0 near the port and env 1 behind the station (reset masks, fresh options)."""
    out = [env.reset(seed=seed)]
    for i, state in ((0, NEAR_PORT), (1, BEHIND)):
        mask = np.zeros(N, dtype=np.bool_)
        mask[i] = True
        out.append(env.reset(options={"state": state, "reset_mask": mask}))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
@pytest.mark.parametrize("hold", [1, 10])
@pytest.mark.parametrize("mode, config", [("NextStep", {}), ("SameStep", {"uncertainty": UNC}),
                                          ("NextStep", {"station_motion": "circle"}),
                                          ("SameStep", {"station_motion": "random", "station_speed": 0.01,
                                                        "uncertainty": UNC})],
                         ids=["exact-next-step", "uncertain-same-step", "circle-station-next-step",
                              "random-station-uncertain-same-step"])
def test_the_vector_env_is_n_single_envs_bit_for_bit(shield, hold, mode, config):
    native, sync = _pair(shield, hold, mode, **config)
    started = _start(native, 5)
    _same(started, _start(sync, 5))
    port = started[-1][1]["port"]
    moving = config.get("station_motion", "fixed") != "fixed"
    rng = np.random.default_rng(0)
    ended = {"terminated": 0, "truncated": 0, "collided": 0, "docked": 0}
    for t in range(300 // hold):
        a = _actions(t, rng, port)
        got, want = native.step(a), sync.step(a)
        _same(got, want, (t,))
        port = got[4]["port"]
        if moving:
            assert np.any(port[:, 2:4] != 0.0)  # the ports move (and the comparison covers them)
        ended["terminated"] += int(got[2].sum())
        ended["truncated"] += int(got[3].sum())
        final = got[4].get("final_info", got[4])
        ended["docked"] += int((final.get("docked", np.zeros(N, bool)) & got[2]).sum())
        ended["collided"] += int((final.get("collided", np.zeros(N, bool)) & got[2]).sum())
    # the run went through every kind of episode end (so the autoreset paths were compared too)
    assert ended["docked"] >= 1 and ended["truncated"] >= 1
    assert (ended["collided"] >= 1) != shield  # unshielded, env 1 collides; shielded it never does


def test_make_vec_gives_the_native_env_registered_as_the_vector_entry_point():
    env = gym.make_vec("SliderDock-v0", num_envs=4)
    assert isinstance(env, SliderDockVectorEnv) and isinstance(env, gym.vector.VectorEnv)
    assert gym.spec("SliderDock-v0").vector_entry_point == "slider_gym.vector:SliderDockVectorEnv"
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.max_episode_steps == slider_gym.MAX_EPISODE_STEPS
    single = gym.make("SliderDock-v0")
    assert env.single_action_space == single.action_space
    assert env.single_observation_space == single.observation_space
    assert env.action_space == batch_space(single.action_space, 4)
    assert env.observation_space == batch_space(single.observation_space, 4)
    assert gym.make_vec("SliderDock-v0", num_envs=2, autoreset_mode="SameStep").metadata["autoreset_mode"] \
        is AutoresetMode.SAME_STEP
    assert isinstance(gym.make_vec("SliderDock-v0", num_envs=2, vectorization_mode="sync"), gym.vector.SyncVectorEnv)
    with pytest.raises(ValueError, match="hold"):
        gym.make_vec("SliderDock-v0", num_envs=2, hold=0)
    with pytest.raises(ValueError, match="no_such_field"):
        gym.make_vec("SliderDock-v0", num_envs=2, no_such_field=1)


def _dock_env_0(env, mode):
    """Env 0 starts near the port and docks within the run; returns the step results up to two steps after."""
    env.reset(seed=1, options={"state": NEAR_PORT})
    a = np.tile([-0.02, 0.0, 0.0], (N, 1))
    results = []
    for _ in range(300):
        results.append(env.step(a))
        if len(results) >= 3 and results[-3][2][0]:
            return results[-3:]
    raise AssertionError("env 0 did not dock")


def test_next_step_autoreset_resets_on_the_step_after_the_end():
    env = gym.make_vec("SliderDock-v0", num_envs=N, autoreset_mode="NextStep")
    (_, _, term, _, info), (obs, rew, term2, trunc2, info2), _ = _dock_env_0(env, "NextStep")
    assert term.all() and info["docked"].all() and info["is_success"].all()
    # the step after: every env restarts, its action ignored
    assert not term2.any() and not trunc2.any() and np.all(rew == 0.0)
    assert np.all(info2["time"] == 0.0) and np.all(np.hypot(info2["state"][:, 0], info2["state"][:, 1]) >= 1.5)
    np.testing.assert_array_equal(obs[:, :2], info2["estimate"][:, :2].astype(np.float32))


def test_same_step_autoreset_returns_the_new_episode_and_the_final_one_in_info():
    env = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=N, autoreset_mode="SameStep"))
    (obs, rew, term, _, info), _, _ = _dock_env_0(env, "SameStep")
    assert term.all() and np.all(rew > 50.0)  # the docking bonus
    assert info["_final_obs"].all() and info["_final_info"].all()
    assert info["final_info"]["docked"].all() and info["final_info"]["_shield_u"].all()
    assert np.all(np.hypot(*np.stack(info["final_obs"].tolist())[:, :2].T) <= 0.05)  # the final observation
    # the returned observation, state and shield keys are the new episode's (its reset info)
    assert np.all(info["time"] == 0.0) and np.all(np.hypot(info["state"][:, 0], info["state"][:, 1]) >= 1.5)
    # every env ended: the step keys are the new episodes' reset values (nothing applied)
    assert info["_shield_in_envelope"].all() and info["_shield_u"].all() and not info["shield_u"].any()
    np.testing.assert_allclose(obs[:, :2], info["estimate"][:, :2].astype(np.float32))


def test_disabled_autoreset_holds_an_ended_env_until_a_masked_reset():
    env = gym.make_vec("SliderDock-v0", num_envs=2, autoreset_mode="Disabled")
    env.reset(seed=0, options={"state": NEAR_PORT})
    mask = np.array([False, True])
    env.reset(seed=[None, 9], options={"reset_mask": mask})  # env 1 elsewhere, far from docking
    a = np.tile([-0.02, 0.0, 0.0], (2, 1))
    for _ in range(300):
        _, _, term, _, info = env.step(a)
        if term[0]:
            break
    frozen = env.unwrapped.states[0].copy()
    obs, rew, term, trunc, info = env.step(a)
    assert not term[0] and rew[0] == 0.0 and not info["_state"][0] and info["_state"][1]
    np.testing.assert_array_equal(env.unwrapped.states[0], frozen)  # not advanced
    obs, info = env.reset(options={"reset_mask": np.array([True, False])})
    assert info["_state"][0] and not info["_state"][1] and info["time"][0] == 0.0
    assert env.step(a)[4]["_state"].all()


@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_infos_have_the_single_env_keys_as_batched_arrays(shield):
    env = gym.make_vec("SliderDock-v0", num_envs=5)
    if shield:
        env = ShieldedVectorEnv(env)
    single = gym.make("SliderDock-v0")
    if shield:
        single = ShieldWrapper(single)
    obs, info = env.reset(seed=0)
    _, single_info = single.reset(seed=0)
    step_keys = reset_keys = set(STEP_INFO_KEYS) | (set(SHIELD_KEYS) if shield else set())
    assert set(single_info) == reset_keys
    assert set(info) == reset_keys | {"_" + k for k in reset_keys}
    _, _, _, _, info = env.step(np.zeros((5, 3)))
    _, _, _, _, single_info = single.step(np.zeros(3))
    assert set(single_info) == step_keys
    assert set(info) == step_keys | {"_" + k for k in step_keys}
    for k in step_keys:
        v, s = info[k], single_info[k]
        assert info["_" + k].dtype == np.bool_ and info["_" + k].all()
        assert v.shape == (5, *np.shape(s)), k
        if isinstance(s, np.ndarray):
            assert v.dtype == s.dtype, k
        else:
            assert v.dtype == {bool: np.bool_, float: np.float64, int: np.int64}[type(s)], k


def _only(info: dict, keys: list[str]) -> dict:
    """``info`` restricted to ``keys`` and their masks (and the SameStep mode's final observation and info, the
    latter restricted too)."""
    out = {}
    for k, v in info.items():
        if k in ("final_info",):
            out[k] = _only(v, keys)
        elif k.lstrip("_") in keys or k.lstrip("_") in ("final_obs", "final_info"):
            out[k] = v
    return out


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_info_keys_build_only_those_keys_and_change_nothing_else(shield, mode):
    """A stack asked for some info keys reports those (with their masks) at every reset, step and final
    info, equal to the full stack's, and the same observations, rewards, flags and shield state; an unknown
    key or a string is refused by each layer, naming the key."""
    from experiments.rollout import make_vector_env

    keys = ["h", "is_success", "time"] + (["shield_status", "shield_in_envelope"] if shield else [])
    kw = dict(num_envs=4, shield=shield, autoreset_mode=mode, max_episode_steps=60, uncertainty=UNC)
    full, lean = make_vector_env(**kw), make_vector_env(info_keys=keys, **kw)
    tv = full.unwrapped.config.theta_v  # starts with the port just out of view: the shield acquires the lock
    starts = np.array([[1.0, 0.0, math.pi + s * (tv + d), 0.0, 0.0, 0.0] for s, d in ((1, 0.05), (-1, 0.1), (1, 0.2),
                                                                                       (-1, 0.02))])
    rng = np.random.default_rng(1)
    a, b = full.reset(seed=3, options={"state": starts}), lean.reset(seed=3, options={"state": starts})
    _same(_only(a[1], keys), b[1])
    at_reset = keys  # a reset has every key a step has
    assert set(b[1]) == set(at_reset) | {"_" + k for k in at_reset}
    finals = acquired = 0
    for t in range(130):  # two time limits, autoresets in both modes
        actions = rng.uniform(-0.1, 0.1, (4, 3))
        before = full.lock_mode.copy() if shield else None
        a, b = full.step(actions), lean.step(actions)
        _same(a[:4], b[:4])
        _same(_only(a[4], keys), b[4])
        finals += "final_info" in b[4]
        if shield:  # the lock mode and the memory are the shield's state, not infos
            _same(full.lock_mode, lean.lock_mode)
            _same(full.memory, lean.memory)
            acquired += int(((before != full.lock_mode) & ~(a[2] | a[3])).sum()) if t < 59 else 0
    assert finals == (2 if mode == "SameStep" else 0)
    assert acquired >= 2 or not shield  # the lock modes changed while stepping, not only at resets

    for make, bad in ((lambda k: gym.make_vec("SliderDock-v0", num_envs=2, info_keys=k), "shield_u"),
                      (lambda k: ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=2), info_keys=k), "h"),
                      (lambda k: make_vector_env(2, shield=False, info_keys=k), "shield_status"),
                      (lambda k: make_vector_env(2, info_keys=k), "hh")):
        with pytest.raises(ValueError, match=repr(bad).replace("[", "\\[")):
            make(["is_success", bad])
        with pytest.raises(TypeError, match="string"):
            make("is_success")


@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_gymnasium_checkers(shield):
    """Gymnasium 1.4 has no checker for vector environments; its checks that apply to one (spaces,
    the reset's return, options, fresh data on every call, written to allow the SameStep mode), and
    the passive checks of each sub-environment's observation."""
    for mode in ("NextStep", "SameStep"):
        env = gym.make_vec("SliderDock-v0", num_envs=4, autoreset_mode=mode)
        if shield:
            env = ShieldedVectorEnv(env)
        for space in (env.single_action_space, env.action_space):
            check_action_space(space)
        for space in (env.single_observation_space, env.observation_space):
            check_observation_space(space)
        check_reset_return_type(env)
        check_reset_options(env)
        obs, info = env_reset_passive_checker(env, seed=3)
        one = gym.make_vec("SliderDock-v0", num_envs=1, autoreset_mode=mode)  # it reads `if terminated`: N = 1
        check_returned_data_not_reused(ShieldedVectorEnv(one) if shield else one)
        for sub in iterate(env.observation_space, obs):
            check_obs(sub, env.single_observation_space, "reset")
        # determinism under a seed: the same observations, rewards and infos
        env.action_space.seed(0)
        actions = [env.action_space.sample() for _ in range(5)]
        runs = []
        for _ in range(2):
            run = [env.reset(seed=11)]
            run += [env.step(a) for a in actions]
            runs.append(run)
        assert data_equivalence(runs[0], runs[1], exact=True)
        for obs, rew, term, trunc, info in runs[0][1:]:
            assert obs in env.observation_space and rew.dtype == np.float64
            assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == (4,)


def test_the_compiled_generator_draws_what_numpy_draws():
    rng = np.random.default_rng(12345)
    rng.integers(0, 2)  # leaves a buffered 32-bit half, which the compiled draws must keep
    reference = np.random.default_rng(12345)
    reference.integers(0, 2)
    row = np.zeros(4, dtype=np.uint64)
    pcg64.pack(rng, row)
    got = [pcg64.next_double(row) for _ in range(1000)] + [pcg64.uniform(row, -math.pi, math.pi) for _ in range(10)]
    want = list(reference.random(1000)) + [reference.uniform(-math.pi, math.pi) for _ in range(10)]
    assert got == want
    pcg64.unpack(row, rng)
    assert rng.bit_generator.state == reference.bit_generator.state
    assert rng.integers(0, 2**31) == reference.integers(0, 2**31) and rng.choice(5) == reference.choice(5)


@pytest.mark.slow
@pytest.mark.parametrize("n", [5, 64, 300])  # the parallel kernels' tasks: 1, 8 and 32 environments each
@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_parallel_kernel_equals_the_serial_one(shield, n):
    results = []
    for parallel in (False, True):
        env = gym.make_vec("SliderDock-v0", num_envs=n, hold=5, parallel=parallel, uncertainty=UNC,
                           start_view="any", max_episode_steps=200)
        if shield:
            env = ShieldedVectorEnv(env)
        assert env.unwrapped.parallel is parallel
        rng = np.random.default_rng(3)
        run = [env.reset(seed=2)]
        run += [env.step(rng.uniform(-0.5, 0.5, (n, 3))) for _ in range(50)]
        results.append(run)
    _same(results[0], results[1])


def test_the_default_is_adaptive_where_a_step_has_enough_periods(monkeypatch):
    """``parallel=None`` times the kernels (``slider_gym.threads.KernelChoice``) from PARALLEL_MIN_PERIODS periods a
    step over 2 environments on, and starts parallel; below that it runs serial (``benchmarks/bench_env.py
    --threads-sweep`` measures where a parallel step can pay)."""
    from slider_gym import threads
    from slider_gym.vector import PARALLEL_MIN_PERIODS

    monkeypatch.setattr(threads, "cpu_allotment", lambda: 2)

    def chosen(n, hold, parallel=None):
        choice = gym.make_vec("SliderDock-v0", num_envs=n, hold=hold, parallel=parallel).unwrapped.kernel_choice
        return choice.adaptive, choice.parallel

    assert chosen(8, 10) == chosen(PARALLEL_MIN_PERIODS, 1) == chosen(1024, 1) == (True, True)
    assert chosen(8, 1) == chosen(PARALLEL_MIN_PERIODS - 1, 1) == chosen(1, 100) == (False, False)
    assert chosen(8, 10, parallel=False) == (False, False) and chosen(2, 1, parallel=True) == (False, True)


def test_bad_actions_are_refused_and_change_nothing():
    env = gym.make_vec("SliderDock-v0", num_envs=2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((2, 3)))
    env.reset(seed=0)
    before = env.unwrapped.states.copy()
    for bad, match in ((np.zeros((3, 3)), "shape"), (np.array([[0, 0, np.nan], [0, 0, 0]]), "finite"),
                       (np.array([["a"] * 3] * 2), "real")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.states, before)
    with pytest.raises(TypeError, match="SliderDockVectorEnv"):
        ShieldedVectorEnv(gym.wrappers.vector.RecordEpisodeStatistics(gym.make_vec("SliderDock-v0", num_envs=2)))
    with pytest.raises(ValueError, match="cannot override"):
        ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=2), a=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_the_table_ends_episodes_as_in_the_single_env(shield):
    """A smaller table (4.5 m) and a port drifting off it (0.2 m/s along +y): the vector env ends episodes off
    the table (terminated, ``off_table``) and when the port leaves (truncated, ``port_off_table``) exactly as N
    single envs do."""
    config = {"table_half_x": 4.5, "table_half_y": 4.5, "station_motion": "constant", "station_speed": 0.2,
              "station_course": math.pi / 2, "terminate_on_collision": False}
    native = gym.make_vec("SliderDock-v0", num_envs=N, autoreset_mode="NextStep", max_episode_steps=5000, **config)
    wrappers = [ShieldWrapper] if shield else []
    if shield:
        native = ShieldedVectorEnv(native)
    sync = gym.make_vec("SliderDock-v0", num_envs=N, vectorization_mode="sync", max_episode_steps=5000,
                        vector_kwargs={"autoreset_mode": "NextStep"}, wrappers=wrappers, **config)
    got = native.reset(seed=11)
    _same(got, sync.reset(seed=11))
    info = got[1]
    seen = {"off_table": 0, "port_off_table": 0}
    for t in range(2400):
        # envs 0 and 1 drive straight away from the port at full speed (off the table); env 2 waits at rest
        # (the port leaves the table first)
        rel = info["state"][:, :2] - info["port"][:, :2]
        a = np.zeros((N, 3))
        a[:2, :2] = 0.5 * rel[:2] / np.hypot(rel[:2, :1], rel[:2, 1:2])
        got = native.step(a)
        _same(got, sync.step(a), (t,))
        _, _, terminated, truncated, info = got
        if "off_table" in info:
            seen["off_table"] += int((info["off_table"] & terminated).sum())
            seen["port_off_table"] += int((info["port_off_table"] & truncated).sum())
        if seen["port_off_table"]:
            break
    assert seen["off_table"] >= 2 and seen["port_off_table"] >= 1


@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_the_vector_env_renders_a_tuple_of_frames_as_sync_vector_env(shield):
    """``render_mode="rgb_array"``: one frame per environment, each the single environment's frame bit for bit
    (hold 1: the same trail), and ``render_fps`` the simulated rate of the frames, ``1 / (dt * hold)``."""
    native = gym.make_vec("SliderDock-v0", num_envs=2, render_mode="rgb_array")
    sync = gym.make_vec("SliderDock-v0", num_envs=2, vectorization_mode="sync", render_mode="rgb_array",
                        wrappers=[ShieldWrapper] if shield else None)
    if shield:
        native = ShieldedVectorEnv(native)
    assert native.render_mode == "rgb_array" and native.metadata["render_fps"] == 100.0
    native.reset(seed=4)
    sync.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(5):
        a = rng.uniform(-0.5, 0.5, (2, 3))
        native.step(a)
        sync.step(a)
    frames, want = native.render(), sync.render()
    assert type(frames) is tuple and len(frames) == 2
    for f, w in zip(frames, want):
        assert f.dtype == np.uint8 and f.ndim == 3 and f.tobytes() == w.tobytes()
    assert frames[0].tobytes() != frames[1].tobytes()
    held = gym.make_vec("SliderDock-v0", num_envs=2, hold=10)
    assert held.metadata["render_fps"] == pytest.approx(10.0)
    assert RepeatActionCost(gym.make("SliderDock-v0"), 10).metadata["render_fps"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="render_mode"):
        gym.make_vec("SliderDock-v0", num_envs=2, render_mode="human")


def test_the_shielded_vector_env_forwards_the_vector_attributes():
    base = gym.make_vec("SliderDock-v0", num_envs=3, hold=5, autoreset_mode="SameStep")
    env = ShieldedVectorEnv(base)
    assert env.autoreset_mode is AutoresetMode.SAME_STEP and env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert env.num_envs == 3 and env.hold == 5 and env.config is base.config
    assert env.single_observation_space == base.single_observation_space
    assert env.single_action_space == base.single_action_space
    assert env.action_space == base.action_space and env.observation_space == base.observation_space
    assert env.render_mode is None and env.spec is base.spec
    assert env.metadata["info_enums"]["shield_status"](2).name == "FALLBACK"
    env.reset(seed=1)
    assert len(env.np_random) == 3 and env.np_random_seed == (1, 2, 3)


def test_output_columns_are_the_outputs_views_copied_or_compared():
    """kernels.output_columns (the vector env's step infos in one pass) gives what kernels.output's views give:
    h and the applied action copied, violation h < 0, each flag row its output > 0.5; arrays of their own."""
    from slider_gym import kernels

    rng = np.random.default_rng(5)
    outs = rng.normal(size=(30, kernels.N_OUT))
    for o in (kernels.O_DOCKED, kernels.O_LOCKED, kernels.O_CLIPPED):
        outs[:, o] = rng.integers(0, 2, 30)
    h, violation, applied, rows = kernels.output_columns(outs, np.array([kernels.O_DOCKED, kernels.O_LOCKED,
                                                                          kernels.O_CLIPPED]))
    np.testing.assert_array_equal(h, kernels.output(outs, "h"))
    np.testing.assert_array_equal(violation, kernels.output(outs, "h") < 0.0)
    np.testing.assert_array_equal(applied, kernels.output(outs, "applied_action"))
    for row, name in zip(rows, ("docked", "locked", "clipped")):
        np.testing.assert_array_equal(row, kernels.output(outs, name) > 0.5)
        assert 0 < row.sum() < 30
    assert not any(np.shares_memory(x, outs) for x in (h, violation, applied, rows))
