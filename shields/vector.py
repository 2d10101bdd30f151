"""The CBF shield on the native vector environment: one compiled loop projects and steps every plant.

:class:`ShieldedVectorEnv` is to :class:`slider_gym.vector.SliderDockVectorEnv` what
:class:`shields.ShieldWrapper` is to SliderDock-v0: every control period, every
environment's action is replaced by the shield's projection at that environment's
state estimate before the plant sees it, with the finite-time lock mode
(``qp.AUTO_LOCK``) and a certificate memory per environment.

Why a wrapper here, and not an option of the vector environment: the floors
(``tests/test_layout.py``) keep ``slider_gym`` free of ``shields``, so the
environment cannot call the QP. Why not a plain wrapper that projects the batch and
then calls the environment's ``step``: with ``hold`` > 1 the shield must re-project
inside the hold, every period, at the state the previous period reached; that is
the vector environment's compiled loop. So the wrapper replaces the period loop: its
kernel (:func:`shielded_step`) is the unshielded environment's loop
(:func:`slider_gym.kernels.hold_loop`) with the shield as its per-period command hook
(:func:`_shield_hook`: :func:`shields.qp.project_one` at the environment's estimate
and port), over the environment's own state arrays, and the environment does the rest (the checks, the autoreset, its
infos) through its stepping protocol (``prepare_step``, ``finish_step``). With the
same seeds and actions the trajectories and infos are those of N
``ShieldWrapper(gym.make("SliderDock-v0"))`` stacks, bit for bit (``tests/test_vector_env.py``).

Only the ``"fast"`` backend runs in a compiled loop; for the ``"cvxpy"`` reference, use
``ShieldWrapper`` on single environments.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import numpy as np
from gymnasium.vector import VectorWrapper
from numba import njit

from shields import delay, qp
from shields.envelope import envelope
from shields.infos import INFO_ENUMS
from shields.shield import Shield
from shields.wrapper import ACQUIRING, LOCKED, SHIELD_FIELDS, SHIELD_KEYS, start_info
from shields.wrapper import SHIELD_START_KEYS, SHIELD_STEP_KEYS  # noqa: F401  (re-exported: the vector env's keys)
from slider_gym import kernels
from slider_gym.kernels import Envs, Results, Step  # by name: numba rebuilds a record in a parallel region from a global
from slider_gym.jit import kernel, stack_array
from slider_gym.vector import SliderDockVectorEnv, add_info_arrays, info_key_subset


class ShieldArrays(NamedTuple):
    """The shield's per-environment arrays, the command hook's record in the compiled loop."""

    params: np.ndarray
    """The shield's parameters (:func:`shields.margins.shield_params`)."""
    memory: np.ndarray
    """(N,) int64 the certificate memories (updated)."""
    res: np.ndarray
    """(N, ``qp.N_RES``) the last period's projection: u, u_policy, slack, h, out_b, correction."""
    active: np.ndarray
    """(N, 3) bool the last period's active rows."""
    status: np.ndarray
    """(N,) int64 the last period's status."""
    mode: np.ndarray
    """(N,) int64 the last period's mode."""
    counts: np.ndarray
    """(N, 3) int64 the periods per status (accumulated)."""
    delay: int
    """The actuation delay the shield is designed for [periods] (``shield.delay``)."""
    pending: np.ndarray
    """(N, max(delay, 1), 3) the commands each environment's shield sent and its plant has not applied yet, oldest
    first (updated)."""
    predicted: np.ndarray
    """(N, 6) with a delay, the states the last period's projections were made at (the estimates, predicted
    through it); unused without one."""
    plant: np.ndarray
    """The model's plant vector (:func:`slider_gym.kernels.plant_vector`), which the prediction integrates."""
    motion: np.ndarray
    """``(dt [s], substeps, u_max_x, u_max_y, u_max_w)``: the prediction's period and box."""


@kernel
def _shield_hook(i, up, u, envs, sh, work):
    """The shield as the loop's command hook (:func:`slider_gym.kernels.hold_loop`): ``u`` is the projection of
    ``up`` at environment ``i``'s estimate and port (``qp.project_one_work``, ``AUTO_LOCK``, its certificate
    memory), and the projection's outputs go to its row of ``sh`` (:class:`ShieldArrays`). The module's one
    call into the QP."""
    r = sh.res[i]
    wf, wi, wb = work
    rup = qp.result_u_policy(r)
    for j in range(3):
        rup[j] = up[j]
    x = envs.estimates[i]
    if sh.delay > 0:
        x = sh.predicted[i]
        delay.predict_into(envs.estimates[i], sh.pending[i], sh.delay, sh.plant, sh.motion[0], int(sh.motion[1]),
                           sh.motion[2:5], x)
    st, md = qp.project_one_work(x, envs.ports[i, :4], up, qp.AUTO_LOCK, sh.params, sh.memory[i], r,
                                 sh.active[i], kernels.hook_work(wf), wi, wb)
    sh.status[i], sh.mode[i] = st, md
    sh.memory[i] = qp.result_memory(r)
    sh.counts[i, st] += 1
    ru = qp.result_u(r)
    for j in range(3):
        u[j] = ru[j]
    if sh.delay > 0:  # u is applied d periods from now; the oldest command in flight is applied now
        q = sh.pending[i]
        for k in range(sh.delay - 1):
            for j in range(3):
                q[k, j] = q[k + 1, j]
        for j in range(3):
            q[sh.delay - 1, j] = ru[j]
    qp.set_correction(r)
    return kernels.OK


N_SHIELD_WORK = kernels.N_WORK + qp.N_PACKED_WORK
"""Floats of one chunk's scratch (:func:`_shielded_chunk`): the loop's floats, then a checked projection's block
(:func:`shields.qp.split_work`), so that the loop's and the projection's floats are contiguous."""


@kernel
def _shielded_env(i, step, envs, res, sh, work):
    kernels.hold_loop(i, step, envs, res, sh, work, _shield_hook, kernels.generator_estimate, kernels.plant_propagate)


@kernel
def _shielded_chunk(first, stop, step, envs, res, sh):
    """The shielded vector environment's chunk kernel (:func:`slider_gym.kernels.run_serial`): its environments
    ``first .. stop - 1``, with one scratch on the stack (the loop's and the projection's floats, the
    projection's integers and bools)."""
    w = stack_array(N_SHIELD_WORK)
    _, wi, wb, _ = qp.split_work(w[kernels.N_WORK:])
    work = (w[:kernels.N_WORK + qp.N_PROJ_WORK], wi, wb)
    kernels.run_range(first, stop, step, envs, res, sh, _shielded_env, work)


@njit(cache=True)
def shielded_step(step, envs, res, sh):
    """:func:`slider_gym.kernels.vector_step` with the shield: each period, each environment's action is
    projected at its estimate (:func:`_shield_hook`) and the projection is applied.

    Each environment's port ``envs.ports[i, :4]`` (its position and velocity at the period's start) goes to
    the projection, as :class:`shields.ShieldWrapper` passes ``env.unwrapped.port[:4]``. ``step``, ``envs``,
    ``res`` are :func:`slider_gym.kernels.vector_step`'s; ``sh`` the fields of the shield's
    :class:`ShieldArrays` (a record or a plain tuple): its memories are updated, its last period's outputs written, and its
    ``counts`` accumulate the statuses of every period.
    """
    kernels.run_serial(Step(*step), Envs(*envs), Results(*res), ShieldArrays(*sh), _shielded_chunk)


@njit(cache=True, parallel=True)
def shielded_step_parallel(step, envs, res, sh):
    """:func:`shielded_step` with the environments spread over numba's threads
    (:func:`slider_gym.kernels.run_parallel`); the same answers."""
    kernels.run_parallel(Step(*step), Envs(*envs), Results(*res), ShieldArrays(*sh), _shielded_chunk)


class ShieldedVectorEnv(VectorWrapper):
    """The CBF shield on every environment of a :class:`slider_gym.vector.SliderDockVectorEnv`, every period.

    The vector counterpart of :class:`shields.ShieldWrapper` (whose docstring documents
    the shield, the lock mode and the info keys): the same projection, at each
    environment's state estimate (never the observation), with the finite-time lock
    mode and a certificate memory per environment, and the same info keys
    (:data:`SHIELD_KEYS`, every reset and every step, as small ints where categorical,
    ``metadata["info_enums"]``), as arrays with the batch first and ``"_" + key`` masks. With the environment's
    ``hold``, the shield re-projects the held action every period. See the module
    docstring for why this is a wrapper that runs its own compiled loop.

    It must wrap the vector environment itself (nothing between them may change the
    actions). Per-environment shield state: :attr:`memory` (N,), :attr:`lock_mode` (N,)
    int64 (:class:`shields.infos.LockMode`) and :attr:`status_counts` (N, 3) periods per
    status (:class:`shields.infos.Status`). The vector environment's attributes
    (``num_envs``, the spaces, ``metadata`` with ``autoreset_mode``, ``render_mode``,
    ``spec``, ``np_random``, ``autoreset_mode``, ``hold``, ``config``) are the wrapped
    environment's, and ``render()`` is its frames.

    Parameters
    ----------
    env : SliderDockVectorEnv
        ``gymnasium.make_vec("SliderDock-v0", num_envs=N, ...)``.
    info_keys : sequence of str, optional
        Only these of the shield's info keys (:data:`SHIELD_KEYS`) are built and reported (the environment's own keys are the environment's ``info_keys``); ``None``, the
        default, is all of them.
    **overrides
        Shield-only fields of :class:`slider_gym.SliderConfig` (:data:`shields.wrapper.SHIELD_FIELDS`),
        as for :class:`shields.ShieldWrapper`.
    """

    def __init__(self, env: SliderDockVectorEnv, info_keys: Sequence[str] | None = None, **overrides: Any):
        if not isinstance(env, SliderDockVectorEnv):
            raise TypeError(f"ShieldedVectorEnv must wrap a SliderDockVectorEnv directly (the shield runs in its "
                            f"compiled loop), got {type(env).__name__}; put other wrappers outside the shield")
        super().__init__(env)
        known = set(env.config.to_dict())
        owned = sorted(k for k in overrides if k in known and k not in SHIELD_FIELDS)
        if owned:
            raise ValueError(f"ShieldedVectorEnv cannot override {owned}: the environment owns them; "
                             f"shield-only fields are {list(SHIELD_FIELDS)}")
        self.info_keys = info_key_subset(info_keys, SHIELD_KEYS, "ShieldedVectorEnv")
        self._keys = SHIELD_KEYS if self.info_keys is None else self.info_keys
        self.shield = Shield(env.config.replace(**overrides) if overrides else env.config)
        self.metadata = {**env.metadata, "info_enums": INFO_ENUMS}
        n = env.num_envs
        self.memory = np.zeros(n, dtype=np.int64)
        self.lock_mode = np.full(n, int(LOCKED), dtype=np.int64)
        # the episodes' starts (SHIELD_START_KEYS), set at each reset
        self._in_envelope = np.zeros(n, dtype=np.bool_)
        self._lock_in_envelope = np.zeros(n, dtype=np.bool_)
        self._envelope = np.zeros(n, dtype=np.int64)
        self.status_counts = np.zeros((n, 3), dtype=np.int64)
        self._res = np.zeros((n, qp.N_RES))
        self._active = np.zeros((n, 3), dtype=np.bool_)
        self._status = np.zeros(n, dtype=np.int64)
        self._mode = np.zeros(n, dtype=np.int64)
        self.delay = self.shield.delay
        self.pending = np.zeros((n, max(self.delay, 1), 3))
        self.predicted = np.zeros((n, 6))
        cfg = self.shield.config
        motion = np.array([cfg.dt, cfg.substeps, *cfg.u_max], dtype=np.float64)
        self._arrays = tuple(ShieldArrays(self.shield.params, self.memory, self._res, self._active, self._status,
                                          self._mode, self.status_counts, self.delay, self.pending, self.predicted,
                                          self.shield._plant, motion))  # a plain tuple: numba types it faster

    def reset(self, *, seed=None, options=None):
        mask = None if options is None else options.get("reset_mask")
        obs, infos = self.env.reset(seed=seed, options=options)
        envs = range(self.num_envs) if mask is None else np.flatnonzero(mask)
        for i in envs:
            self._reset_shield(int(i), infos)
        return obs, infos

    def step(self, actions):
        base: SliderDockVectorEnv = self.env
        u, run = base.prepare_step(actions)
        step = base.kernel_choice.select(shielded_step, shielded_step_parallel)
        step(*base.loop_args(u, run), self._arrays)
        obs, rewards, terminated, truncated, infos, stepped, final, reset = base.finish_step(run)
        any_stepped, any_final = bool(stepped.any()), bool(final.any())
        values = self.step_info(self._keys) if (any_stepped or any_final) and self._keys else {}
        if any_stepped:  # the lock mode is the shield's state, whatever info keys are asked for
            modes = values["shield_lock_mode"] if "shield_lock_mode" in values else self._lock_modes()
            self.lock_mode[stepped] = modes[stepped]
        if values:
            if any_stepped:
                add_info_arrays(infos, values if not any_final else {k: v.copy() for k, v in values.items()},
                                stepped)
            if any_final:
                add_info_arrays(infos["final_info"], values, final)
        if reset.any():
            for i in np.flatnonzero(reset):
                self._reset_shield(int(i), infos)
        return obs, rewards, terminated, truncated, infos

    @property
    def autoreset_mode(self):
        """The wrapped environment's ``autoreset_mode`` (also ``metadata["autoreset_mode"]``)."""
        return self.env.autoreset_mode

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """The wrapped environment's ``call`` (:meth:`slider_gym.vector.SliderDockVectorEnv.call`: ``render``)."""
        return self.env.call(name, *args, **kwargs)

    @property
    def hold(self) -> int:
        """The wrapped environment's ``hold``: control periods per step, each projected."""
        return self.env.hold

    @property
    def config(self):
        """The environment's :class:`slider_gym.SliderConfig` (the shield's is ``shield.config``)."""
        return self.env.config

    def step_info(self, keys: Sequence[str] = SHIELD_KEYS) -> dict[str, np.ndarray]:
        """:class:`shields.ShieldWrapper`'s step keys (or those of them in ``keys``) for every environment, from
        the last period's outputs and the episodes' starts."""
        cols = _Columns(*qp.record_columns(self._res)) if _RECORD_KEYS.intersection(keys) else None
        return {key: _SHIELD_STEP_INFO[key](self, cols) for key in keys}

    def _lock_modes(self, theta_v: np.ndarray | None = None) -> np.ndarray:
        """Every environment's lock mode in the last period (int64, ``LockMode``), from the half-angle its rows
        used (``theta_v``, read off the result records when not given)."""
        if theta_v is None:
            theta_v = qp.result_fields(self._res).theta_v
        return (theta_v != self.shield.config.theta_v).astype(np.int64)

    def _reset_shield(self, i: int, infos: dict[str, Any]) -> None:
        """Environment ``i`` starts an episode: its memory is cleared, its lock mode set from the envelope,
        and :class:`shields.ShieldWrapper`'s reset keys are added to ``infos``."""
        base: SliderDockVectorEnv = self.env
        # the environment's commands in flight at the reset (zeros, or its reset option), where the shield is told
        # the plant's delay; zeros otherwise (a study of a shield told another delay)
        self.pending[i] = 0.0
        if self.delay and self.delay == base.config.uncertainty.delay:
            self.pending[i, :self.delay] = base._pending[i, :self.delay]
        cover = envelope(base.states[i], self.shield.config, base.ports[i, :4],
                         self.pending[i, :self.delay] if self.delay else None)
        self.lock_mode[i] = LOCKED if cover.lock else ACQUIRING
        self.memory[i] = 0
        self._in_envelope[i], self._lock_in_envelope[i], self._envelope[i] = cover.keepout, cover.lock, int(cover.flags)
        if self._keys:
            cfg = self.shield.config
            values = start_info(cover, LOCKED if cover.lock else ACQUIRING, cfg.theta_v if cover.lock else cfg.theta_v_bar)
            base._add_info(infos, {k: values[k] for k in self._keys}, i)


_RECORD_KEYS = frozenset(("shield_u_policy", "shield_u", "shield_intervened", "shield_correction", "shield_h",
                          "shield_b", "shield_slack", "shield_lock_mode", "shield_theta_v", "shield_lock_certified"))
"""The step keys read off the result records (one compiled pass, :func:`shields.qp.record_columns`)."""


class _Columns(NamedTuple):
    """:func:`shields.qp.record_columns`' arrays, by name (fresh arrays: the infos take them over)."""

    u: np.ndarray
    u_policy: np.ndarray
    slack: np.ndarray
    h: np.ndarray
    b: np.ndarray
    theta_v: np.ndarray
    correction: np.ndarray
    lock_certified: np.ndarray
    intervened: np.ndarray


def _col(field: str):
    return lambda env, cols: getattr(cols, field)


_SHIELD_STEP_INFO = {
    "shield_u_policy": _col("u_policy"),
    "shield_u": _col("u"),
    "shield_intervened": _col("intervened"),
    "shield_correction": _col("correction"),
    "shield_h": _col("h"),
    "shield_b": _col("b"),
    "shield_active": lambda env, cols: env._active.copy(),
    "shield_slack": _col("slack"),
    "shield_status": lambda env, cols: env._status.copy(),
    "shield_mode": lambda env, cols: env._mode.copy(),
    "shield_lock_mode": lambda env, cols: env._lock_modes(cols.theta_v),
    "shield_theta_v": _col("theta_v"),
    "shield_lock_certified": _col("lock_certified"),
    "shield_in_capture": lambda env, cols: env._mode == qp.CAPTURE,
    "shield_in_envelope": lambda env, cols: env._in_envelope.copy(),
    "shield_lock_in_envelope": lambda env, cols: env._lock_in_envelope.copy(),
    "shield_envelope": lambda env, cols: env._envelope.copy(),
}
"""How each of :data:`SHIELD_KEYS` is read off :class:`ShieldedVectorEnv`'s arrays (and the records' columns),
in that order."""
