"""SliderDock-v0 as a native vector environment: N plants stepped in one compiled call."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from gymnasium import error, logger
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from slider_gym import kernels, pcg64, station
from slider_gym.config import MAX_DELAY, SliderConfig
from slider_gym.env import (PlantDraw, SliderDockEnv, check_reset_options, episode_start, pending_start, reset_info,
                            validate_pending)
from slider_gym.threads import KernelChoice

PARALLEL_MIN_PERIODS = 32
"""With ``parallel=None`` (the default), the parallel kernel is tried (the choice is adaptive,
:class:`slider_gym.threads.KernelChoice`) where a step advances at least this many control periods in all
(``num_envs * hold``) over at least 2 environments: below that a parallel region costs more than it saves
(``benchmarks/bench_env.py --threads-sweep`` measures it), and the kernel is serial."""
STEP_INFO_KEYS = ("state", "estimate", "port", "time", "is_success", "h", "violation", "locked", "docked", "collided",
                  "off_table", "port_off_table", "action_clipped", "applied_action", "cost")
"""The info keys of every step (and reset) of :class:`slider_gym.env.SliderDockEnv`."""


def info_key_subset(keys: Sequence[str] | None, known: Sequence[str], owner: str) -> tuple[str, ...] | None:
    """``keys`` checked against ``known``, as a tuple (``None``: every key, kept as ``None``).

    Raises ``TypeError`` for a single string (a key, not a sequence of keys) and ``ValueError`` naming a key
    that is not one of ``known``.
    """
    if keys is None:
        return None
    if isinstance(keys, str):
        raise TypeError(f"{owner}: info_keys must be a sequence of info keys, got the string {keys!r}")
    keys = tuple(keys)
    unknown = [k for k in keys if k not in known]
    if unknown:
        raise ValueError(f"{owner}: info_keys {unknown} are not its info keys; they are {list(known)}")
    return tuple(dict.fromkeys(keys))


def add_info_arrays(infos: dict[str, Any], values: Mapping[str, np.ndarray], mask: np.ndarray) -> dict[str, Any]:
    """Merge per-environment ``values`` (arrays with the batch first) into the vector ``infos`` where ``mask``.

    The same layout as :meth:`gymnasium.vector.VectorEnv._add_info` gives N single
    environments' infos: each key holds an array (zeros, or ``None`` for objects,
    where an environment has no value) and ``"_" + key`` the mask of the
    environments that have one. ``values`` are taken over, not copied, where the
    mask holds for all environments.
    """
    every = bool(mask.all())
    for key, value in values.items():
        if key in infos:
            infos[key][mask] = value[mask]
            infos["_" + key] |= mask
            continue
        if every:
            array = value
        else:
            array = (np.full(value.shape, None, dtype=object) if value.dtype == object
                     else np.zeros(value.shape, dtype=value.dtype))
            array[mask] = value[mask]
        infos[key] = array
        infos["_" + key] = mask.copy()
    return infos


class SliderDockVectorEnv(VectorEnv):
    r"""
    ## Description

    `num_envs` independent copies of SliderDock-v0 (:class:`slider_gym.env.SliderDockEnv`,
    whose docstring documents the task, the spaces, the reward, the starts and the
    ends), as a native :class:`gymnasium.vector.VectorEnv`: all the state is held in
    arrays with the batch first, and one compiled call
    (:func:`slider_gym.kernels.vector_step`) advances every plant, with the same period
    function (:func:`slider_gym.kernels.task_period`) as the single environment. With
    the same seeds and actions it produces the same trajectories, rewards and infos
    as `num_envs` single environments in `gymnasium.make("SliderDock-v0")`'s stack
    (time limit included), bit for bit (`tests/test_vector_env.py`).

    ```python
    import gymnasium as gym
    import slider_gym
    envs = gym.make_vec("SliderDock-v0", num_envs=1024)          # this class (vector_entry_point)
    envs = gym.make_vec("SliderDock-v0", num_envs=8, hold=10, autoreset_mode="SameStep")
    ```

    This environment does not filter actions: wrap it in `shields.vector.ShieldedVectorEnv`
    for the CBF safety shield, which runs inside the same compiled loop.

    ## Spaces

    `single_action_space` and `single_observation_space` are the single environment's;
    `action_space` and `observation_space` are batched with
    `gymnasium.vector.utils.batch_space`: actions `(num_envs, 3)` float32 (float64 is
    taken too), observations `(num_envs, 8)` float32.

    ## Hold

    `hold` (default 1): each action is held for `hold` control periods inside the
    compiled call, the rewards summed, stopping at the first period that terminates
    or truncates: Gymnasium's `RepeatAction(hold)` around each environment, at the
    cost of one call. The infos are those of the last period, but for `cost`, which is
    summed over the held periods (the periods in violation since the last step; as
    `slider_gym.wrappers.RepeatActionCost` around each environment).

    ## Autoreset

    `metadata["autoreset_mode"]` is `AutoresetMode.NEXT_STEP` by default, as in
    Gymnasium's `SyncVectorEnv` and `CartPoleVectorEnv`: the `step` after an episode
    ends resets that environment (its action is ignored; reward 0, not terminated,
    not truncated, the reset's observation and info). `autoreset_mode="SameStep"`
    resets it within the step that ended it, returning the new episode's observation
    and info with `info["final_obs"]` and `info["final_info"]` (as `SyncVectorEnv`
    does; SB3's convention). `autoreset_mode="Disabled"`: an environment that has
    ended is not advanced (reward 0, not terminated, not truncated, no info) until
    `reset(options={"reset_mask": mask})`.

    ## Seeding

    Each environment has its own generator, as the single environment's
    `np_random` (`np_random` is the tuple of them): `reset(seed=s)` seeds environment
    `i` with `s + i`, `reset(seed=[s_0, ..., s_n-1])` with `s_i`, and an autoreset
    continues the generator. Start and plant draws happen in Python at a reset, on
    those generators; the per-period draws of a noisy state estimate happen inside
    the compiled loop, on a copy of the generator's state
    (:mod:`slider_gym.pcg64`), which is copied back before Python draws again.

    ## Station

    The station options of the single environment (`station_motion`, `station_speed`,
    `station_turn_rate`, `station_course`) hold for every environment: each has its own
    trajectory (`trajectories` (num_envs, `slider_gym.station.N_TRAJ`), a random one drawn
    at each of its episodes' starts from its own generator, in the single environment's
    order) and its port now (`ports` (num_envs, 6), `(p_x, p_y, v_x, v_y, a_x, a_y)`),
    which the compiled loop moves every period; `info["port"]` is `ports`.

    ## Info

    Every `reset` and `step` returns the single environment's info keys
    (:data:`STEP_INFO_KEYS`) as arrays with the batch first, each with the
    `"_" + key` mask, laid out as `SyncVectorEnv` lays out N single environments'
    infos. `info_keys=(...)` asks for only those of them (the others are not built, which
    makes a step of a few environments markedly cheaper; the performance page has the
    figures); the default, `None`, is every key.

    ## Arguments

    `num_envs`; `max_episode_steps` (the registration's 6000; `None` for no time
    limit); `hold`; `autoreset_mode` (an `AutoresetMode` or its value); `info_keys` (above); `parallel`
    (`True`: spread the environments over numba's threads, `prange`; `False`: serial; the answers do not
    depend on it. The default, `None`, is adaptive where a step advances :data:`PARALLEL_MIN_PERIODS`
    periods in all and the process is allotted 2 CPUs or more (:func:`slider_gym.threads.cpu_allotment`:
    its affinity, numba's threads, `OMP_NUM_THREADS`, Ray's `num_cpus`): it times the steps and runs
    whichever kernel is faster now, re-probing the other now and then, so that it follows the machine's
    load (:class:`slider_gym.threads.KernelChoice`); elsewhere it is serial. :attr:`parallel` is whether the
    last step ran parallel, :attr:`kernel_choice` the choice itself. numba's default
    layer, OpenMP where it is installed, keeps its workers spinning between calls, which is
    what makes the second core pay for a call of a few ms; on a machine loaded with other work
    spinning workers can stall a call for a scheduler time slice, and a script can choose the
    `workqueue` layer (its workers sleep) with `numba.config.THREADING_LAYER` before the first
    parallel call, as `benchmarks/bench_env.py --threading-layer workqueue` does); and, as for the
    single environment, `config=` or any `slider_gym.SliderConfig` field as a keyword. Reset options: `state` ((6,) for
    every environment, or (num_envs, 6)), `plant` (a mapping, for every environment), `pending` (the commands
    in flight under an actuation delay `d`: (d, 3) for every environment, or (num_envs, d, 3); `pending` is
    the (num_envs, d, 3) copy of them now) and `reset_mask`. `render_mode`: `None` or `"rgb_array"` (below).

    ## Rendering

    With `render_mode="rgb_array"`, `render()` returns a tuple of `num_envs` frames, as
    `SyncVectorEnv` does: environment `i`'s frame is the single environment's
    (`slider_gym.render.FrameRenderer`, in the port's frame), with its trail sampled once
    per step (every `hold` periods). `metadata["render_fps"]` is `1 / (dt * hold)`, the
    simulated rate of the frames (one per step), so that a video of them plays in real
    time; the single environment's is `1 / dt`.

    ## Stepping protocol for wrappers

    A wrapper that replaces the period kernel (the shield, `shields.vector`) calls
    :meth:`prepare_step` (the checked actions and the mask of environments that
    step), runs its own compiled loop on the records of :meth:`loop_args`: the step's inputs, `arrays`
    (the per-environment state, :class:`slider_gym.kernels.Envs`) and `results` (what the step writes,
    :class:`slider_gym.kernels.Results`), and calls :meth:`finish_step`, which resets and reports.

    ## Version History

    - v0, slider-dock 0.5.0: the plant integrates as the single env's (`integrator`); `parallel=None`
      times its steps and runs the faster kernel (`kernel_choice`).
    - v0, slider-dock 0.2.0: initial version (`info_keys` and the parallel default are
      0.3.0's).
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, hold: int = 1,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, parallel: bool | None = None,
                 render_mode: str | None = None, config: SliderConfig | Mapping[str, Any] | None = None,
                 info_keys: Sequence[str] | None = None, **kwargs: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if isinstance(hold, bool) or not isinstance(hold, (int, np.integer)) or hold < 1:
            raise ValueError(f"hold must be a positive integer, got {hold!r}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or int(max_episode_steps) < 1):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"SliderDockVectorEnv's render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        # the single environment validates the config and the keywords, and defines the spaces
        single = SliderDockEnv(config=config, **kwargs)
        self.config: SliderConfig = single.config
        self.num_envs = int(num_envs)
        self.hold = int(hold)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.max_steps = 0 if max_episode_steps is None else int(max_episode_steps)  # the kernel's: 0 = none
        self.autoreset_mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) \
            else AutoresetMode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": 1.0 / (self.config.dt * self.hold)}
        self.render_mode = render_mode
        self.info_keys = info_key_subset(info_keys, STEP_INFO_KEYS, "SliderDockVectorEnv")
        self.kernel_choice = KernelChoice(parallel, worth_trying=self.num_envs >= 2
                                          and self.num_envs * self.hold >= PARALLEL_MIN_PERIODS)
        self.single_action_space = single.action_space
        self.single_observation_space = single.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        self.task = kernels.task_params(self.config)
        self.noisy = self.config.uncertainty.noisy
        self.plant_draws = [PlantDraw(self.config) for _ in range(n)]
        self.states = np.zeros((n, 6))
        self.estimates = np.zeros((n, 6))
        self.plants = np.array([p.vector for p in self.plant_draws])
        # the stations' trajectories (drawn per episode for station_motion="random") and the ports now
        self.trajectories = np.zeros((n, station.N_TRAJ))
        if self.config.station_motion != "random":
            self.trajectories[:] = station.trajectory(self.config)
        self.ports = np.zeros((n, 6))
        self.rng_rows = np.zeros((n, 4), dtype=np.uint64)
        self.steps = np.zeros(n, dtype=np.int64)
        self._pending = np.zeros((n, MAX_DELAY, 3))  # the commands in flight (kernels.Envs.pending), see pending
        self.rewards = np.zeros(n)
        self.costs = np.zeros(n)  # the periods in violation over the last step's hold
        self.flags = np.zeros((n, 2), dtype=np.bool_)  # terminated, truncated of the last step
        self.outs = np.zeros((n, kernels.N_OUT))
        self.observations = np.zeros((n, 8), dtype=np.float32)
        self.codes = np.zeros(n, dtype=np.int64)
        # the same arrays as the compiled loop's records (kernels.Envs, kernels.Results)
        self.arrays = kernels.Envs(self.states, self.estimates, self.plants, self.trajectories, self.ports,
                                   self.rng_rows, self.steps, self._pending)
        self.results = kernels.Results(self.rewards, self.costs, self.flags, self.outs, self.observations, self.codes)
        self._records = (tuple(self.arrays), tuple(self.results))  # as plain tuples: numba types them faster
        self._ended = np.zeros(n, dtype=np.bool_)  # the episode ended in the last step (not yet reset)
        self._generators: list[np.random.Generator | None] = [None] * n
        self._seeds: list[int | None] = [None] * n
        self._has_reset = False
        self._trails: list[list[tuple[float, float]]] = [[] for _ in range(n)]  # kept only when rendering
        self._renderer = None

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every environment (or those of ``options["reset_mask"]``); ``seed`` as ``SyncVectorEnv``'s."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"If seeds are passed as a list the length must match num_envs={n} but got "
                                 f"length={len(seeds)}.")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with a True value, "
                             f"got {mask!r}")
        options = check_reset_options(options)
        states = options.pop("state", None)
        per_env = states is not None and np.ndim(states) == 2
        if per_env and len(states) != n:
            raise ValueError(f"reset option 'state' must be one state (6,) or one per environment ({n}, 6), "
                             f"got {len(states)} states")
        pending = options.pop("pending", None)
        if pending is not None:  # checked before any environment is reset
            d = self.config.uncertainty.delay
            if np.ndim(pending) == 3:
                if len(pending) != n:
                    raise ValueError(f"reset option 'pending' must be one queue ({d}, 3) or one per environment "
                                     f"({n}, {d}, 3), got {len(pending)} queues")
                pending = [validate_pending(p, d) for p in pending]
            else:
                pending = [validate_pending(pending, d)] * n
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            opts = dict(options)
            if states is not None:
                opts["state"] = states[i] if per_env else states
            if pending is not None:
                opts["pending"] = pending[i]
            info = self.reset_env(int(i), seeds[i], opts)
            infos = self._add_info(infos, info, int(i))
        self._has_reset = True
        return self.observations.copy(), infos

    def step(self, actions):
        """Advance every environment by ``hold`` periods of its action, in one compiled call."""
        u, run = self.prepare_step(actions)
        step = self.kernel_choice.select(kernels.vector_step, kernels.vector_step_parallel)
        step(*self.loop_args(u, run))
        obs, rewards, terminated, truncated, infos, _, _, _ = self.finish_step(run)
        return obs, rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """A tuple of ``num_envs`` RGB frames (uint8 (H, W, 3)), one per environment, as ``SyncVectorEnv``'s."""
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; use gym.make_vec(..., render_mode='rgb_array')")
            return None
        if not self._has_reset:
            raise error.ResetNeeded("SliderDockVectorEnv: call reset() before render()")
        if self._renderer is None:
            from slider_gym.render import FrameRenderer

            self._renderer = FrameRenderer(self.config)
        frames = []
        for i in range(self.num_envs):
            rel = self.states[i].copy()
            rel[:2] -= self.ports[i, :2]
            frames.append(self._renderer.rgb_array(rel, np.asarray(self._trails[i])))
        return tuple(frames)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...] | None:
        """``SyncVectorEnv.call("render")``: :meth:`render`'s tuple of frames. Libraries written for
        ``SyncVectorEnv`` render through ``call`` (skrl's Gymnasium wrapper does). The environments here are
        rows of arrays, not objects, so ``render`` is the only name this calls; any other raises
        ``AttributeError``."""
        if name == "render":
            return self.render(*args, **kwargs)
        raise AttributeError(f"SliderDockVectorEnv.call({name!r}): only 'render' can be called per environment "
                             f"(the environments are rows of arrays, not objects)")

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @property
    def parallel(self) -> bool:
        """Whether the last step ran the parallel kernel (before the first step: whether the first will);
        :attr:`kernel_choice` (a :class:`slider_gym.threads.KernelChoice`) holds how it chooses."""
        return self.kernel_choice.parallel

    @property
    def pending(self) -> np.ndarray:
        """The commands in flight under the declared actuation delay ``d = config.uncertainty.delay``: a float64
        ``(num_envs, d, 3)`` copy, oldest first, as the single environment's ``pending`` per environment."""
        return self._pending[:, :self.config.uncertainty.delay].copy()

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """The environments' generators (their states brought up to date with the compiled draws)."""
        for i in range(self.num_envs):
            self._generator(i, None)
        return tuple(self._generators)

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        return tuple(self._seeds)

    # ------------------------------------------------------------------ the stepping protocol
    def prepare_step(self, actions) -> tuple[np.ndarray, np.ndarray]:
        """The checked actions, as a C-contiguous float32 or float64 (N, 3) array, and the mask of the
        environments that step now (not those an autoreset or ``Disabled`` mode holds back).

        Raises ``ResetNeeded`` before the first reset, ``ValueError`` for actions of the
        wrong shape, not real or not finite (nothing is changed then).
        """
        if not self._has_reset:
            raise error.ResetNeeded("SliderDockVectorEnv: call reset() before step()")
        a = actions if type(actions) is np.ndarray else np.asarray(actions)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got shape {a.shape}")
        if a.dtype not in (np.float64, np.float32):
            if a.dtype.kind not in "iuf":
                raise ValueError(f"actions must be real numbers (not {a.dtype}), got {actions!r}")
            a = a.astype(np.float64)
        a = np.ascontiguousarray(a)
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise ValueError(f"actions must be finite; environment {i} got {a[i].tolist()}; nothing was changed")
        return a, ~self._ended

    def finish_step(self, run: np.ndarray):
        """After the compiled loop: check its codes, autoreset, and report.

        Returns ``(observations, rewards, terminated, truncated, infos, stepped, final, reset)``:
        the step's results, and the masks of the environments whose step info is in ``infos``
        (``stepped``), in ``infos["final_info"]`` (``final``, the ``SameStep`` mode's ended
        episodes) and of those reset now (``reset``), for a wrapper to add its own keys.
        """
        n = self.num_envs
        bad = run & (self.codes != kernels.OK)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"SliderDockVectorEnv: environment {i}'s command from state {self.states[i].tolist()} "
                             f"would give a non-finite state; that environment stays at its last finite state")
        terminated = self.flags[:, 0] & run
        truncated = self.flags[:, 1] & run
        rewards = np.where(run, self.rewards, 0.0)
        ended = terminated | truncated
        any_ended = bool(ended.any())  # each reduction once: on a few environments they cost as much as the step
        infos: dict[str, Any] = {}
        if self.render_mode is not None:
            for i in np.flatnonzero(run):
                self._trails[i].append((self.states[i, 0] - self.ports[i, 0], self.states[i, 1] - self.ports[i, 1]))
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            reset = self._ended.copy()
            stepped, final = run, np.zeros(n, dtype=np.bool_)
            any_final, any_reset = False, bool(reset.any())
            self._ended = ended
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            reset = ended
            stepped, final = (run & ~ended if any_ended else run), ended
            any_final = any_reset = any_ended
        else:  # DISABLED
            reset = np.zeros(n, dtype=np.bool_)
            stepped, final = run, np.zeros(n, dtype=np.bool_)
            any_final = any_reset = False
            self._ended = self._ended | ended
        any_stepped = bool(stepped.any())
        values = self.step_info() if (any_stepped or any_final) else {}
        if any_stepped:
            add_info_arrays(infos, values if not any_final else {k: v.copy() for k, v in values.items()}, stepped)
        if any_final:
            obs_final = self.observations.copy()
            final_info: dict[str, Any] = {}
            add_info_arrays(final_info, values, final)
            fo = np.full(n, None, dtype=object)
            for i in np.flatnonzero(final):
                fo[i] = obs_final[i]
            infos["final_obs"], infos["_final_obs"] = fo, final.copy()
            infos["final_info"], infos["_final_info"] = final_info, final.copy()
        if any_reset:
            for i in np.flatnonzero(reset):
                infos = self._add_info(infos, self.reset_env(int(i), None, {}), int(i))
        return self.observations.copy(), rewards, terminated, truncated, infos, stepped, final, reset

    def loop_args(self, actions: np.ndarray, run: np.ndarray) -> tuple[tuple, tuple, tuple]:
        """The compiled loop's arguments for one step: the fields of its records :class:`slider_gym.kernels.Step`
        (``actions`` and ``run`` from :meth:`prepare_step`, the hold, the time limit, the task's parameters),
        :class:`~slider_gym.kernels.Envs` (:attr:`arrays`) and :class:`~slider_gym.kernels.Results`
        (:attr:`results`), as plain tuples (:func:`slider_gym.kernels.vector_step`)."""
        return (actions, run, self.hold, self.max_steps, self.task), *self._records

    def step_info(self) -> dict[str, np.ndarray]:
        """The step info of every environment, from the last step's arrays: the single environment's keys
        (:data:`STEP_INFO_KEYS`), or those of :attr:`info_keys`."""
        keys = STEP_INFO_KEYS if self.info_keys is None else self.info_keys
        cols = _output_columns(self) if _OUTPUT_KEYS.intersection(keys) else None
        return {key: _STEP_INFO[key](self, cols) for key in keys}

    def reset_env(self, i: int, seed: int | None, options: dict[str, Any]) -> dict[str, Any]:
        """Start a new episode in environment ``i`` (the single environment's draws, in its order, on
        its generator), write its arrays and observation; return its reset info."""
        gen = self._generator(i, seed)
        pending = pending_start(self.config, options)
        state, plant, trajectory, estimate = episode_start(self.config, gen, options, self.plant_draws[i],
                                                           self.trajectories[i], self.task)
        if self.noisy:
            pcg64.pack(gen, self.rng_rows[i])
        self.plant_draws[i] = plant
        self.states[i] = state
        self.estimates[i] = estimate
        self.plants[i] = plant.vector
        self.trajectories[i] = trajectory
        station.port_state(self.trajectories[i], 0.0, self.ports[i])
        self._pending[i] = 0.0
        self._pending[i, :len(pending)] = pending
        self.steps[i] = 0
        self.flags[i] = False
        self._ended[i] = False
        kernels.observe32_port(estimate, self.ports[i], self.observations[i])
        if self.render_mode is not None:
            self._trails[i] = [(state[0] - self.ports[i, 0], state[1] - self.ports[i, 1])]
        info = reset_info(self.config, state, estimate, self.ports[i])
        return info if self.info_keys is None else {key: info[key] for key in self.info_keys}

    def _generator(self, i: int, seed: int | None) -> np.random.Generator:
        """Environment ``i``'s generator, as ``gymnasium.Env.reset(seed=seed)`` keeps it (a new one for a
        seed, else the current one), in step with the compiled draws."""
        if seed is not None or self._generators[i] is None:
            self._generators[i], self._seeds[i] = seeding.np_random(seed)
            if self.noisy:
                pcg64.pack(self._generators[i], self.rng_rows[i])
        elif self.noisy:
            pcg64.unpack(self.rng_rows[i], self._generators[i])
        return self._generators[i]

    def __repr__(self) -> str:
        return f"SliderDockVectorEnv(num_envs={self.num_envs}, hold={self.hold}, autoreset_mode={self.autoreset_mode.value})"


_FLAG_KEYS = ("is_success", "locked", "docked", "collided", "off_table", "port_off_table", "action_clipped")
_FLAG_INDEX = np.array([kernels.O_DOCKED, kernels.O_LOCKED, kernels.O_DOCKED, kernels.O_COLLIDED, kernels.O_OFF_TABLE,
                        kernels.O_PORT_OFF_TABLE, kernels.O_CLIPPED], dtype=np.int64)
"""The flag keys and the outputs they are read off (``> 0.5``), in :func:`slider_gym.kernels.output_columns`'
row order."""
_OUTPUT_KEYS = frozenset(("h", "violation", "applied_action") + _FLAG_KEYS)
"""The step keys read off the periods' outputs (one compiled pass, :func:`slider_gym.kernels.output_columns`)."""


def _output_columns(env) -> dict[str, np.ndarray]:
    h, violation, applied, rows = kernels.output_columns(env.outs, _FLAG_INDEX)
    return {"h": h, "violation": violation, "applied_action": applied, **dict(zip(_FLAG_KEYS, rows))}


def _col(name: str):
    return lambda env, cols: cols[name]


_STEP_INFO = {
    "state": lambda env, cols: env.states.copy(),
    "estimate": lambda env, cols: env.estimates.copy(),
    "port": lambda env, cols: env.ports.copy(),
    "time": lambda env, cols: env.steps * env.config.dt,
    "is_success": _col("is_success"),
    "h": _col("h"),
    "violation": _col("violation"),
    "locked": _col("locked"),
    "docked": _col("docked"),
    "collided": _col("collided"),
    "off_table": _col("off_table"),
    "port_off_table": _col("port_off_table"),
    "action_clipped": _col("action_clipped"),
    "applied_action": _col("applied_action"),
    "cost": lambda env, cols: env.costs.copy(),
}
"""How each step info key is read off :class:`SliderDockVectorEnv`'s arrays, in :data:`STEP_INFO_KEYS`' order."""
