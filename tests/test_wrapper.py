"""Tests of shields.wrapper.ShieldWrapper on SliderDock-v0.

The wrapper must: apply exactly the shield's float64 output; read the exact state,
not the observation; record itself in env.spec; honour overrides; compose with
RescaleAction and RepeatAction; run the finite-time visual-lock mode switching; be
deterministic; refuse non-finite actions without touching the state; and give the
same actions with the "cvxpy" backend as with "fast".
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.wrappers import RepeatAction

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from agents import AdversarialAgent, NominalController, nominal_command
from shields import Shield, ShieldWrapper, qp
from shields.envelope import envelope, lock_time_bound
from shields.infos import INFO_ENUMS, EnvelopeFlag, LockMode, Mode, Status
from shields.wrapper import SHIELD_START_KEYS
from slider_gym.barriers import barrier_values
from slider_gym.config import SliderConfig
from slider_gym import kernels
from slider_gym.dynamics import inertial_to_body, propagate_period
from slider_gym.wrappers import ExactState

CFG = SliderConfig()
SHIELD_KEYS = {
    "shield_u_policy", "shield_u", "shield_intervened", "shield_correction", "shield_h", "shield_active",
    "shield_slack", "shield_status", "shield_lock_mode", "shield_theta_v", "shield_in_capture",
}


def _make(**kwargs):
    return gym.make("SliderDock-v0", **kwargs)


class ZeroObservation(gym.ObservationWrapper):
    """Garbage observations: the shield must not depend on them."""

    def observation(self, observation):
        return np.zeros_like(observation)


def _adversarial_action(state, a=CFG.a):
    """Full speed towards (-a, 0), inside the keep-out, turning towards the port (deterministic)."""
    d = np.array([-a, 0.0]) - state[:2]
    lin = 0.5 * d / np.max(np.abs(d))
    return np.array([lin[0], lin[1], 0.5 * math.sin(math.atan2(-state[1], -state[0]) - state[2])])


# ----------------------------------------------------------------- info and applied action
def test_info_keys_and_the_env_applies_exactly_the_shield_output():
    env = ShieldWrapper(_make(start_view="any"))
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=1)
    assert info["shield_lock_mode"] in (LockMode.LOCKED, LockMode.ACQUIRING)
    keys, statuses, n, n_intervened = None, set(), 0, 0
    plant = env.unwrapped.plant.vector
    params, coeffs = plant[:kernels.N_PLANT_PARAMS], plant[kernels.N_PLANT_PARAMS:]
    while True:
        prev = env.unwrapped.state.copy()
        action = rng.uniform(-0.8, 0.8, 3)  # partly outside U: the shield must bring it back
        obs, reward, terminated, truncated, info = env.step(action)
        n += 1
        if keys is None:
            keys = set(info)
            assert SHIELD_KEYS <= keys
        assert set(info) == keys
        u = info["shield_u"]
        assert u.dtype == np.float64 and u.shape == (3,)
        assert info["applied_action"].dtype == np.float64
        assert info["applied_action"].tobytes() == u.tobytes()  # no float32 rounding, no clipping
        assert not info["action_clipped"]
        assert np.all(np.abs(u) <= np.array(CFG.u_max))
        # the env integrated exactly u from the previous state
        new = propagate_period(prev, inertial_to_body(prev[2], u), CFG.dt, CFG.substeps, params, coeffs)
        assert new.tobytes() == info["state"].tobytes()
        np.testing.assert_array_equal(info["shield_u_policy"], action)
        assert isinstance(info["shield_intervened"], bool)
        assert info["shield_intervened"] == (not np.array_equal(u, action))
        assert info["shield_correction"] == pytest.approx(np.linalg.norm(u - action), abs=1e-15)
        assert info["shield_active"].dtype == np.bool_ and info["shield_active"].shape == (3,)
        assert info["shield_slack"].shape == (3,) and info["shield_h"].shape == (3,)
        assert info["shield_lock_mode"] in (LockMode.LOCKED, LockMode.ACQUIRING)
        assert info["shield_theta_v"] == (CFG.theta_v if info["shield_lock_mode"] == LockMode.LOCKED else CFG.theta_v_bar)
        assert isinstance(info["shield_in_capture"], bool)
        statuses.add(info["shield_status"])
        n_intervened += info["shield_intervened"]
        if terminated or truncated:
            break
    assert truncated and n == 6000  # 60 s of random actions, never a collision
    assert statuses <= {Status.OPTIMAL, Status.RELAXED, Status.FALLBACK} and Status.FALLBACK not in statuses
    assert all(type(v) is int for v in statuses)  # plain ints: what tensor libraries take
    assert n_intervened > n // 4
    assert env.status_counts["optimal"] + env.status_counts["relaxed"] == n


def test_shield_reads_the_exact_state_not_the_observation():
    rng = np.random.default_rng(2)
    actions = rng.uniform(-0.6, 0.6, (400, 3))
    plain = ShieldWrapper(_make(start_view="any"))
    blind = ShieldWrapper(ZeroObservation(_make(start_view="any")))
    o1, _ = plain.reset(seed=7)
    o2, _ = blind.reset(seed=7)
    assert np.any(o1 != 0) and np.all(o2 == 0)
    n_intervened = 0
    for a in actions:
        _, _, t1, _, i1 = plain.step(a)
        o2, _, t2, _, i2 = blind.step(a)
        assert np.all(o2 == 0)
        assert i1["shield_u"].tobytes() == i2["shield_u"].tobytes()
        assert i1["shield_status"] == i2["shield_status"]
        np.testing.assert_array_equal(i1["shield_h"], i2["shield_h"])
        n_intervened += i1["shield_intervened"]
        assert t1 == t2
        if t1:
            break
    assert n_intervened > 10


# ----------------------------------------------------------------- spec and overrides
def test_spec_records_the_wrapper_and_round_trips():
    env = ShieldWrapper(_make(), margin=0.0)
    wspec = env.spec.additional_wrappers[-1]
    assert wspec.name == "ShieldWrapper"
    assert wspec.entry_point == "shields.wrapper:ShieldWrapper"
    assert wspec.kwargs == {"backend": "fast", "margin": 0.0}
    assert ShieldWrapper(_make()).spec.additional_wrappers[-1].kwargs == {"backend": "fast"}

    for remade in (gym.make(env.spec), gym.make(EnvSpec.from_json(env.spec.to_json()))):
        assert isinstance(remade, ShieldWrapper)
        assert remade.shield.config.margin == 0.0 and remade.unwrapped.config.margin == 1.0
        assert remade.spec.additional_wrappers == env.spec.additional_wrappers
        # same behaviour
        env.reset(seed=3)
        remade.reset(seed=3)
        for a in np.random.default_rng(3).uniform(-0.6, 0.6, (50, 3)):
            i1, i2 = env.step(a)[-1], remade.step(a)[-1]
            assert data_equivalence(i1, i2)


def test_overrides():
    env = ShieldWrapper(_make(), margin=0.0, theta_v_bar=0.01)
    assert env.shield.config.margin == 0.0
    assert env.shield.config.theta_v_bar == 0.01
    assert env.unwrapped.config.margin == 1.0
    assert env.unwrapped.config.theta_v_bar == CFG.theta_v_bar
    assert ShieldWrapper(_make()).shield.config == env.unwrapped.config
    # the override is used: out of view, the acquiring half-angle is the overridden one
    env.reset(options={"state": [2.0, 0.0, math.pi + 1.0, 0.0, 0.0, 0.0]})
    assert env.step([0.0, 0.0, 0.0])[-1]["shield_theta_v"] == 0.01
    with pytest.raises(ValueError, match="unknown"):
        ShieldWrapper(_make(), margni=0.0)
    with pytest.raises(ValueError):
        ShieldWrapper(_make(), margin=-1.0)
    with pytest.raises(ValueError, match="backend"):
        ShieldWrapper(_make(), backend="osqp")
    with pytest.raises(TypeError):
        ShieldWrapper(gym.make("Pendulum-v1"))


def test_plant_overrides_cannot_void_the_certificate():
    try:
        env = ShieldWrapper(_make(), u_max=1.0)
    except ValueError:
        return  # refusing the override is a fix too
    env.reset(seed=0)
    info = env.step([0.9, 0.9, 0.9])[-1]
    assert info["applied_action"].tobytes() == info["shield_u"].tobytes()


# ----------------------------------------------------------------- composition
@pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32")
def test_rescale_action_outside_the_shield():
    env = gym.wrappers.RescaleAction(ShieldWrapper(_make(max_episode_steps=3000)), -1.0, 1.0)
    env.reset(seed=4)
    info = env.step(np.array([1.0, 1.0, 1.0]))[-1]
    np.testing.assert_array_equal(info["shield_u_policy"], [0.5, 0.5, 0.5])
    info = env.step(np.array([-1.0, 0.0, 0.5]))[-1]
    np.testing.assert_array_equal(info["shield_u_policy"], [-0.5, 0.0, 0.25])
    # an episode of the adversary (full speed into the station), in [-1, 1] units
    obs, info = env.reset(seed=5)
    n_intervened = 0
    capture = CFG.capture
    while True:
        a = _adversarial_action(env.unwrapped.state) / 0.5
        obs, r, terminated, truncated, info = env.step(a)
        n_intervened += info["shield_intervened"]
        s = info["state"]
        if math.hypot(s[0], s[1]) > capture:
            assert info["h"][0] >= 0.0, s
        assert not info["collided"]
        if terminated or truncated:
            break
    # the shield slides it along the cardioid into the approach funnel: it docks (or times out)
    assert (terminated and info["docked"]) or truncated
    assert n_intervened > 1000


def test_adversary_collides_without_the_shield():
    """Makes the test above meaningful: the same adversary, unshielded, enters the keep-out."""
    env = _make(max_episode_steps=3000)
    env.reset(seed=5)
    while True:
        _, _, terminated, truncated, info = env.step(_adversarial_action(env.unwrapped.state))
        if terminated or truncated:
            break
    assert info["collided"] and terminated


def test_repeat_action_reprojects_every_period():
    inner = ShieldWrapper(_make(start_view="any"))
    env = RepeatAction(inner, 5)
    ref = ShieldWrapper(_make(start_view="any"))  # the same, stepped by hand
    env.reset(seed=9)
    ref.reset(seed=9)
    assert inner.timing["solves"] == 0 and math.isnan(inner.timing["mean_us"])
    rng = np.random.default_rng(9)
    total_interventions = 0
    for k in range(60):
        a = rng.uniform(-0.6, 0.6, 3)
        before = inner.timing["solves"]
        _, reward, terminated, truncated, info = env.step(a)
        assert inner.timing["solves"] - before == 5
        n_int, rsum = 0, 0.0
        for _ in range(5):
            _, r, _, _, ri = ref.step(a)
            n_int += ri["shield_intervened"]
            rsum += r
        assert info["state"].tobytes() == ri["state"].tobytes()
        assert info["shield_u"].tobytes() == ri["shield_u"].tobytes()
        assert reward == pytest.approx(rsum, rel=1e-12, abs=1e-12)
        total_interventions += n_int
        assert not (terminated or truncated)
    assert 0 < total_interventions
    assert inner.timing["solves"] == 300


# ----------------------------------------------------------------- finite-time lock
@pytest.mark.parametrize("proposal", ["zero", "nominal", "away"])
@pytest.mark.parametrize("start", [(2.5, 0.0, 1.0), (1.5, 1.5, -2.0), (0.5, 3.0, 2.8), (-1.0, 3.5, -0.3)])
def test_the_lock_is_certified_within_the_derived_time(start, proposal):
    """From the first period after which every period is ``optimal`` (the lock rows at theta_v_bar hard), the
    shield certifies the lock within ``lock_time_bound`` of that period's h and B (docs/safety.md): whatever
    the policy proposes, here nothing, the nominal command, or turning away at the yaw limit."""
    x, y, off = start
    heading = math.atan2(-y, -x) + off  # the port off the view by ``off`` rad
    env = ShieldWrapper(_make(terminate_on_collision=False))
    obs, info = env.reset(seed=0, options={"state": [x, y, heading, 0.0, 0.0, 0.0]})
    assert info["shield_in_envelope"] and not info["shield_lock_certified"]
    ctrl = NominalController()
    rows, first_cert = [], None
    for step in range(3000):
        state = env.unwrapped.state
        if proposal == "zero":
            a = np.zeros(3)
        elif proposal == "nominal":
            a, _ = ctrl.predict(obs)
        else:
            bearing = math.atan2(-state[1], -state[0])
            a = np.array([0.0, 0.0, -math.copysign(CFG.u_max[2], math.remainder(bearing - state[2], math.tau))])
        obs, _, terminated, truncated, info = env.step(a)
        if info["shield_lock_certified"]:
            first_cert = step
            break
        assert math.hypot(*state[:2]) > CFG.capture and not (terminated or truncated)
        ok = info["shield_status"] == Status.OPTIMAL and info["shield_mode"] == Mode.KEEPOUT
        assert info["shield_theta_v"] == CFG.theta_v_bar
        rows.append((ok, float(min(info["shield_h"][1:])), float(min(info["shield_b"][1:]))))
    assert first_cert is not None, "the lock was never certified"
    i0 = max([i + 1 for i, (ok, _, _) in enumerate(rows) if not ok], default=0)
    assert i0 < len(rows), "no optimal period before the certificate: the bound says nothing here"
    bound = lock_time_bound(CFG, rows[i0][1], rows[i0][2])
    assert first_cert - i0 <= math.ceil(bound / CFG.dt) + 1, (i0, first_cert, bound)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finite_time_lock_from_out_of_view(seed):
    env = ExactState(ShieldWrapper(_make(start_view="out_of_view")))
    shield_env = env.env
    ctrl = NominalController()
    obs, info = env.reset(seed=seed)
    assert info["shield_lock_mode"] == LockMode.ACQUIRING and not info["locked"]
    assert shield_env.lock_mode == LockMode.ACQUIRING
    prev_locked = info["locked"]
    first_lock = None
    step = 0
    while True:
        a, _ = ctrl.predict(obs)
        np.testing.assert_array_equal(a, nominal_command(env.unwrapped.state))
        obs, _, terminated, truncated, info = env.step(a)
        step += 1
        # the mode used for this step is set by how the previous step ended
        assert info["shield_lock_mode"] == (LockMode.LOCKED if prev_locked else LockMode.ACQUIRING)
        assert info["shield_theta_v"] == (CFG.theta_v if prev_locked else CFG.theta_v_bar)
        if first_lock is None:
            assert info["shield_lock_mode"] == LockMode.ACQUIRING
            if info["locked"]:
                first_lock = step
        else:
            # once regained, the lock holds (outside the capture radius) until docking or the end
            if math.hypot(*info["state"][:2]) > CFG.capture:
                assert info["locked"], (step, info["state"])
                assert info["shield_lock_mode"] == LockMode.LOCKED
        prev_locked = info["locked"]
        if terminated or truncated:
            break
    assert first_lock is not None and first_lock * CFG.dt <= 30.0
    assert info["docked"]

    # reset() resets the mode: an in-view start is "locked" at once
    r, phi = 2.5, 0.4
    s = [r * math.cos(phi), r * math.sin(phi), math.atan2(-math.sin(phi), -math.cos(phi)), 0.0, 0.0, 0.0]
    obs, info = env.reset(options={"state": s})
    assert info["shield_lock_mode"] == LockMode.LOCKED and shield_env.lock_mode == LockMode.LOCKED
    info = env.step(nominal_command(obs))[-1]
    assert info["shield_lock_mode"] == LockMode.LOCKED and info["shield_theta_v"] == CFG.theta_v


def test_acquiring_from_an_explicit_state_and_back_after_reset():
    env = ShieldWrapper(_make())
    _, info = env.reset(seed=0)  # default start_view="in_view"
    assert info["shield_lock_mode"] == LockMode.LOCKED
    assert env.step([0.0, 0.0, 0.0])[-1]["shield_theta_v"] == CFG.theta_v
    s_out = [2.0, 0.5, math.atan2(-0.5, -2.0) + 2.0, 0.0, 0.0, 0.0]
    assert barrier_values(s_out, CFG.a, CFG.theta_v)[1] < 0
    _, info = env.reset(options={"state": s_out})
    assert info["shield_lock_mode"] == LockMode.ACQUIRING
    for _ in range(3):
        info = env.step(nominal_command(env.unwrapped.state))[-1]
        assert info["shield_lock_mode"] == LockMode.ACQUIRING and info["shield_theta_v"] == CFG.theta_v_bar
        assert np.isclose(info["shield_h"][1], CFG.theta_v_bar + (info["shield_h"][1] - info["shield_h"][2]) / 2)
    _, info = env.reset(seed=0)
    assert info["shield_lock_mode"] == LockMode.LOCKED
    assert env.step([0.0, 0.0, 0.0])[-1]["shield_lock_mode"] == LockMode.LOCKED


# ----------------------------------------------------------------- determinism, timing
def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(ShieldWrapper(_make()), skip_render_check=True)


def test_two_runs_with_the_same_seed_are_identical():
    def run():
        env = ShieldWrapper(_make(start_view="any"))
        rng = np.random.default_rng(10)
        out = [env.reset(seed=10)]
        for _ in range(300):
            out.append(env.step(rng.uniform(-0.7, 0.7, 3)))
        return out, env.timing

    (a, ta), (b, tb) = run(), run()
    assert data_equivalence(a, b)
    for t in (ta, tb):
        assert set(t) == {"solves", "total_s", "mean_us"}
        assert t["solves"] == 300 and t["total_s"] > 0
        assert t["mean_us"] == pytest.approx(1e6 * t["total_s"] / 300)
    for _, _, _, _, info in a[1:]:
        for k, v in info.items():
            assert not (k.endswith("_s") or "wall" in k or "clock" in k), k


# ----------------------------------------------------------------- safety cannot be switched off
@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.1, 0.2], [[0.1, 0.2, 0.3]]])
def test_bad_action_raises_and_leaves_the_state_unchanged(bad):
    env = ShieldWrapper(_make())
    env.reset(seed=11)
    env.step([0.1, 0.0, 0.1])
    before = env.unwrapped.state.copy()
    t_before, mode, solves = env.unwrapped.time, env.lock_mode, env.timing["solves"]
    with pytest.raises(ValueError):
        env.step(bad)
    assert env.unwrapped.state.tobytes() == before.tobytes()
    assert env.unwrapped.time == t_before and env.lock_mode == mode
    assert env.timing["solves"] == solves
    info = env.step([0.1, 0.0, 0.1])[-1]  # still usable
    assert np.all(np.isfinite(info["state"]))


def test_info_does_not_alias_the_callers_action():
    env = ShieldWrapper(_make())
    env.reset(seed=0)
    buf = np.array([0.1, 0.0, 0.0])
    info = env.step(buf)[-1]
    buf[:] = 0.4
    np.testing.assert_array_equal(info["shield_u_policy"], [0.1, 0.0, 0.0])


def test_step_before_reset_raises():
    env = ShieldWrapper(slider_gym.SliderDockEnv())
    with pytest.raises(gym.error.ResetNeeded):
        env.step([0.0, 0.0, 0.0])


# ----------------------------------------------------------------- cvxpy backend
TIGHT_CLARABEL = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 500}


@pytest.mark.parametrize("tight", [False, True], ids=["clarabel_defaults", "clarabel_tightened"])
def test_cvxpy_backend_in_the_wrapper_matches_fast(tight):
    fast = ShieldWrapper(_make(), backend="fast")
    ref = ShieldWrapper(_make(), backend="cvxpy")
    assert ref.shield.backend == "cvxpy"
    assert ref.spec.additional_wrappers[-1].kwargs == {"backend": "cvxpy"}
    if tight:
        # ShieldWrapper has no solver_options argument; swap in a tightened cvxpy shield
        # through its public `shield` attribute (same config).
        ref.shield = Shield(ref.shield.config, "cvxpy", solver_options=TIGHT_CLARABEL)
    # At clarabel's default tolerances an action near a box bound comes back up to ~6e-6 off
    # (REFERENCE-NUMBERS.md: up to 2.4e-5); tightened, the two agree to 1e-6.
    atol = 1e-6 if tight else 5e-5
    fast.reset(seed=12)
    ref.reset(seed=12)
    agent = AdversarialAgent(seed=12)
    n_intervened = 0
    for _ in range(25):
        a, _ = agent.predict(fast.unwrapped.state)
        i1, i2 = fast.step(a)[-1], ref.step(a)[-1]
        np.testing.assert_allclose(i2["shield_u"], i1["shield_u"], rtol=0, atol=atol)
        assert i1["shield_status"] == i2["shield_status"]
        np.testing.assert_array_equal(i1["shield_active"], i2["shield_active"])
        n_intervened += i1["shield_intervened"]
    assert n_intervened > 5
    assert ref.timing["solves"] == 25


def test_reset_reports_the_envelope_of_the_start():
    env = ShieldWrapper(_make())
    _, info = env.reset(options={"state": [2.0, 0.0, math.pi, 0.0, 0.0, 0.0]})
    assert info["shield_in_envelope"] and info["shield_lock_in_envelope"]
    assert info["shield_envelope"] == EnvelopeFlag.NONE
    assert info["shield_lock_mode"] == LockMode.LOCKED
    _, info = env.reset(options={"state": [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]})  # port behind
    assert info["shield_in_envelope"] and not info["shield_lock_in_envelope"]
    assert info["shield_lock_mode"] == LockMode.ACQUIRING
    _, info = env.reset(options={"state": [0.0, 1.5, -math.pi / 2, 0.5, 0.0, 0.0]})  # on the boundary, moving in
    assert not info["shield_in_envelope"] and info["shield_envelope"] & EnvelopeFlag.KEEPOUT_SET
    paper = ShieldWrapper(_make(), margin=0.0)
    _, info = paper.reset(options={"state": [2.0, 0.0, math.pi, 0.0, 0.0, 0.0]})
    assert not info["shield_in_envelope"] and info["shield_envelope"] == EnvelopeFlag.PLAIN_QP


def test_infos_are_numeric_with_the_same_keys_at_reset_and_at_step():
    """Tensor libraries take them as they are: numbers, bools and numeric arrays only, the categorical ones
    small ints named by the enums in ``metadata["info_enums"]``, and a reset has every key a step has."""
    env = ShieldWrapper(_make(start_view="any"))
    assert env.metadata["info_enums"] == INFO_ENUMS and env.metadata["render_fps"] == 100.0
    _, first = env.reset(seed=3)
    infos = [first] + [env.step(a)[-1] for a in np.random.default_rng(3).uniform(-0.6, 0.6, (40, 3))]
    for info in infos:
        assert set(info) == set(first)
        for key, value in info.items():
            assert isinstance(value, (bool, int, float, np.ndarray)), (key, value)
            assert not isinstance(value, np.ndarray) or value.dtype.kind in "bf", (key, value.dtype)
        for key, enum in INFO_ENUMS.items():
            assert type(info[key]) is int and enum(info[key]) == info[key]
        # the start's envelope is repeated at every step of the episode
        assert [info[k] for k in SHIELD_START_KEYS] == [first[k] for k in SHIELD_START_KEYS]
    assert "action" not in first and "applied_action" in first
    # the neutral values of a reset: nothing applied
    assert not first["applied_action"].any() and not first["shield_u"].any() and first["cost"] == 0.0
    assert first["shield_status"] == Status.OPTIMAL and not first["shield_intervened"]


def test_the_envelope_flags_say_what_the_reason_says():
    cfg = SliderConfig()
    for state, flag in (([2.0, 0.0, math.pi, 0.0, 0.0, 0.0], EnvelopeFlag.NONE),
                        ([0.0, 1.5, -math.pi / 2, 0.5, 0.0, 0.0], EnvelopeFlag.KEEPOUT_SET),
                        ([2.0, 0.0, math.pi, 0.0, 0.0, 0.6], EnvelopeFlag.YAW_RATE)):
        cover = envelope(np.array(state), cfg)
        assert cover.flags & flag == flag and bool(cover.flags) == bool(cover.reason) == (not cover.keepout)
    assert envelope(np.array([2.0, 0.0, math.pi, 0.0, 0.0, 0.0]), cfg.replace(margin=0.0)).flags == EnvelopeFlag.PLAIN_QP


def test_the_wrapper_keeps_the_certificate_memory_between_steps():
    env = ShieldWrapper(_make())
    env.reset(options={"state": [2.0, 0.0, math.pi, 0.0, 0.0, 0.0]})
    assert env.memory == 0
    _, _, _, _, info = env.step(np.zeros(3))
    assert env.memory & qp.MEM_KEEPOUT and env.memory & qp.MEM_LOCK
    assert info["shield_mode"] == Mode.KEEPOUT and info["shield_lock_certified"]
    env.reset(seed=1)
    assert env.memory == 0


def test_capture_radius_is_the_tasks_not_the_shields():
    with pytest.raises(ValueError, match="capture_radius"):
        ShieldWrapper(_make(), capture_radius=0.2)
