"""A trained Stable-Baselines3 PPO policy, with SB3's own observation normalisation.

Training (``train.py``) uses the stack, innermost first,
``SliderDock-v0 -> ShieldWrapper -> RepeatAction(hold) -> RescaleAction(-1, 1)``
under SB3's ``VecNormalize``: the network sees normalised observations and acts
in ``[-1, 1]^3`` every ``hold`` control periods, and the shield, inside,
re-projects the held action every period.

:class:`PPOAgent` is that policy outside the training vector env: it normalises
each observation with the saved ``VecNormalize`` statistics
(:meth:`VecNormalize.normalize_obs`, the very function ``VecNormalize`` applies in
training) and calls the model's own :meth:`predict`. It acts in ``[-1, 1]^3`` at the
policy rate; the environment it runs in must hold each action for ``hold``
periods and rescale it to U, as in training (``experiments.rollout.make_env``
builds that stack from the agent's :attr:`hold` and :attr:`action_kind`).

A model saved by ``train.py`` (and each shipped one, in ``agents/models/``: package data,
so a non-editable install has them too) is three files with one stem:

- ``<stem>.zip``: the SB3 model (``PPO.load`` reads it; :func:`load_policy` reads it without
  unpickling, :mod:`agents.model_io`);
- ``<stem>_vecnormalize.json``: SB3's ``VecNormalize`` statistics and settings as JSON
  (:func:`agents.model_io.save_vecnormalize`), absent for a model trained without normalisation;
- ``<stem>.json``: the training command, config, environment config, seed, code revision,
  wall time and evaluation curve.

:func:`load_policy` also reads a plain SB3 zip (with the hold given) and an rl-zoo3 log folder
(``logs/ppo/SliderDock-v0_1/``), and checks what the model's files record (its hold, its
normalisation, the environment it was trained in) against the evaluation; a pickled file
(``*_vecnormalize.pkl``, rl-zoo3's ``vecnormalize.pkl``) loads only with ``allow_pickle``.
"""

from __future__ import annotations

import ast
import json
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agents.model_io import (PICKLE_HELP, UnsafeModelFileError, load_ppo_zip, load_vecnormalize,
                             trained_with_vecnormalize)
from slider_gym.config import SliderConfig

SHIPPED_MODELS = {"ppo-shielded": "ppo_shielded", "ppo-unshielded": "ppo_unshielded", "ppo-penalty": "ppo_penalty",
                  "ppo-lagrangian": "ppo_lagrangian", "ppo-teacher": "ppo_teacher"}
"""Agent name -> file stem of the PPO policies shipped in ``agents/models/`` (``train.py``'s methods, ``ppo_<method>``:
the RL page of the docs)."""


def models_dir() -> Path:
    """The folder of the shipped models inside the installed ``agents`` package."""
    return Path(str(resources.files("agents") / "models"))


def model_files(stem_path: str | Path) -> dict[str, Path]:
    """The files of a model with stem ``stem_path`` (a trailing ``.zip`` is accepted): ``zip``, ``json``, the
    statistics ``vecnormalize`` (JSON) and ``vecnormalize_pkl`` (the legacy pickle)."""
    p = Path(stem_path)
    if p.suffix == ".zip":
        p = p.with_suffix("")
    return {"zip": p.with_name(p.name + ".zip"), "json": p.with_name(p.name + ".json"),
            "vecnormalize": p.with_name(p.name + "_vecnormalize.json"),
            "vecnormalize_pkl": p.with_name(p.name + "_vecnormalize.pkl")}


POLICY_CONFIG_FIELDS = ("dt", "mass", "inertia", "c", "u_max", "a", "theta_v", "station_motion", "station_speed",
                        "station_turn_rate", "station_course")
"""The :class:`SliderConfig` fields a trained policy depends on: the control period, the plant, the command
bound (``RescaleAction`` maps ``[-1, 1]^3`` onto it), the barriers' geometry and the station. The station's
speed, turn rate and course count only when a station moves."""
IGNORABLE = ("hold", *POLICY_CONFIG_FIELDS)
"""What ``ignore_config`` may name: the hold and the :data:`POLICY_CONFIG_FIELDS`."""


class ModelConfigMismatchWarning(UserWarning):
    """A model is evaluated in an environment that differs from its training environment, as asked."""


@dataclass(frozen=True)
class LoadOptions:
    """How :func:`load_policy` reads a model.

    ``allow_pickle``: also read pickled files (``VecNormalize.load``, the zip's cloudpickled entries), which
    runs code from them. ``ignore_config``: fields of :data:`IGNORABLE` on which the evaluation may differ
    from what the model records (with a :class:`ModelConfigMismatchWarning`). ``hold``: the policy period in
    control periods, required for a plain SB3 zip (which records none); for a model that records its hold,
    a different value is an error. ``vecnormalize``: the statistics file of a plain SB3 zip.
    """

    allow_pickle: bool = False
    ignore_config: tuple[str, ...] = ()
    hold: int | None = None
    vecnormalize: str | None = None

    def __post_init__(self) -> None:
        bad = [f for f in self.ignore_config if f not in IGNORABLE]
        if bad:
            raise ValueError(f"ignore_config names unknown field(s) {bad}; choose from {list(IGNORABLE)}")
        if self.hold is not None and (isinstance(self.hold, bool) or int(self.hold) != self.hold or self.hold < 1):
            raise ValueError(f"hold must be a positive integer, got {self.hold!r}")


def config_differences(trained: SliderConfig, evaluated: SliderConfig) -> list[str]:
    """The :data:`POLICY_CONFIG_FIELDS` on which ``evaluated`` differs from ``trained``."""
    moving = trained.station_motion != "fixed" or evaluated.station_motion != "fixed"
    return [f for f in POLICY_CONFIG_FIELDS
            if (moving or f not in ("station_speed", "station_turn_rate", "station_course"))
            and getattr(trained, f) != getattr(evaluated, f)]


def _check_config(what: str, trained: SliderConfig | None, hold: int | None, config: SliderConfig | None,
                  options: LoadOptions) -> int:
    """The hold to evaluate ``what`` at, after checking the evaluation against what the model records."""
    diffs = []
    if options.hold is not None and hold is not None and options.hold != hold:
        diffs.append(("hold", hold, options.hold))
    if hold is None:
        if options.hold is None:
            raise ValueError(f"{what} records no hold (control periods per policy action): give it (--hold)")
        hold = options.hold
    if trained is not None and config is not None:
        diffs += [(f, getattr(trained, f), getattr(config, f)) for f in config_differences(trained, config)]
    refused = [d for d in diffs if d[0] not in options.ignore_config]
    lines = "; ".join(f"{f}: trained {a!r}, evaluated {b!r}" for f, a, b in diffs)
    if refused:
        raise ValueError(f"{what} was trained with other settings than this evaluation ({lines}); evaluate it as "
                         f"trained, or pass --ignore-model-config {' '.join(d[0] for d in refused)} to evaluate "
                         f"it anyway")
    if diffs:
        warnings.warn(f"{what} is evaluated with other settings than it was trained with ({lines}), as asked",
                      ModelConfigMismatchWarning, stacklevel=3)
    return options.hold if options.hold is not None else hold


class PPOAgent:
    """SB3 ``predict`` for a PPO model trained by ``train.py``, with its ``VecNormalize`` statistics.

    Parameters
    ----------
    model : stable_baselines3.PPO
        The trained model; its action space is ``[-1, 1]^3``.
    vec_normalize : stable_baselines3.common.vec_env.VecNormalize or None
        The observation statistics the model was trained with, or None if it was
        trained without normalisation.
    hold : int
        Control periods per policy action (``RepeatAction``'s ``num_repeats``).
    name : str
        For tables.
    action_kind : str
        ``"unit"`` (the default): the model acts in ``[-1, 1]^3``, rescaled to U; ``"physical"``: in U.
    """

    observation_kind = "obs"
    action_kind = "unit"  # actions in [-1, 1]^3, rescaled to U by RescaleAction

    def __init__(self, model, vec_normalize, hold: int, name: str = "ppo", action_kind: str = "unit"):
        if isinstance(hold, bool) or int(hold) != hold or hold < 1:
            raise ValueError(f"hold must be a positive integer, got {hold!r}")
        if action_kind not in ("unit", "physical"):
            raise ValueError(f"action_kind must be 'unit' or 'physical', got {action_kind!r}")
        self.model = model
        self.vec_normalize = vec_normalize
        self.hold = int(hold)
        self.name = name
        self.action_kind = action_kind

    def normalize(self, observation) -> np.ndarray:
        """The observation as the network sees it (``VecNormalize.normalize_obs``, statistics not updated)."""
        if self.vec_normalize is None:
            return np.asarray(observation, dtype=np.float32)
        return self.vec_normalize.normalize_obs(np.asarray(observation))

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """The model's own ``predict`` on the normalised observation: an action in ``[-1, 1]^3``."""
        return self.model.predict(self.normalize(observation), state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def predict_rows(self, observations) -> np.ndarray:
        """Deterministic actions for a batch of observations (N, 8), row i bit for bit :meth:`predict`'s for
        row i alone.

        A batched forward pass rounds differently from a one-row pass (the matrix products
        accumulate in another order), and a one-bit difference in an action changes the
        episode, so the network runs one row at a time; what it saves over calling
        :meth:`predict` per row is SB3's per-call conversions and, for SB3's MLP (a flatten,
        then linear layers and tanh/ReLU), the modules' call machinery: the rows go
        through the very operators the modules call (``torch.nn.functional.linear``,
        ``torch.tanh``), on the same one-row shapes, so the numbers are the same. The
        normalisation is elementwise and runs on the batch. For a policy other than SB3's
        Gaussian MLP policy, this falls back to :meth:`predict` per row.
        """
        import torch
        from stable_baselines3.common.distributions import DiagGaussianDistribution

        obs = self.normalize(observations)
        policy = self.model.policy
        if not (isinstance(policy.action_dist, DiagGaussianDistribution) and not policy.squash_output
                and hasattr(policy, "mlp_extractor") and obs.dtype == np.float32):
            return np.stack([self.model.predict(o, deterministic=True)[0] for o in obs])
        out = np.empty((obs.shape[0], *self.model.action_space.shape), dtype=np.float32)
        layers = self._actor_layers(policy)
        with torch.no_grad():
            x = torch.as_tensor(obs)
            if layers is not None:
                linear = torch.nn.functional.linear
                for i in range(obs.shape[0]):
                    h = x[i:i + 1]
                    for weight, bias, act in layers:
                        h = linear(h, weight, bias)
                        if act is not None:
                            h = act(h)
                    out[i] = h[0].numpy()
            else:
                for i in range(obs.shape[0]):
                    # ActorCriticPolicy._predict, deterministic: the Gaussian's mode, the mean of the action net
                    features = policy.extract_features(x[i:i + 1], policy.pi_features_extractor)
                    out[i] = policy.action_net(policy.mlp_extractor.forward_actor(features))[0].numpy()
        return np.clip(out, self.model.action_space.low, self.model.action_space.high)

    @staticmethod
    def _actor_layers(policy):
        """The actor of SB3's MLP policy as ``(weight, bias, activation or None)`` per linear layer, or None if
        it is anything else (another features extractor, another module, a preprocessing that is not the
        identity on float32 rows)."""
        import gymnasium as gym
        import torch
        from stable_baselines3.common.preprocessing import is_image_space
        from stable_baselines3.common.torch_layers import FlattenExtractor

        space = policy.observation_space
        if (type(policy.pi_features_extractor) is not FlattenExtractor or not isinstance(space, gym.spaces.Box)
                or len(space.shape) != 1 or is_image_space(space)):
            return None  # (a 1-d float Box: preprocessing and flattening are the identity on float32 rows)
        net = policy.mlp_extractor.policy_net
        if type(net) is not torch.nn.Sequential or type(policy.action_net) is not torch.nn.Linear:
            return None
        acts = {torch.nn.Tanh: torch.tanh, torch.nn.ReLU: torch.relu}
        mods = list(net) + [policy.action_net]
        layers = []
        for m in mods:
            if type(m) is torch.nn.Linear:
                layers.append([m.weight, m.bias, None])
            elif type(m) in acts and layers and layers[-1][2] is None:
                layers[-1][2] = acts[type(m)]
            else:
                return None
        return [tuple(layer) for layer in layers]


def _observation_venv():
    """A one-env DummyVecEnv with SliderDock-v0's spaces, for ``VecNormalize.load`` to attach to."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import slider_gym  # noqa: F401  (registers SliderDock-v0)

    def thunk():
        env = gym.make("SliderDock-v0")
        ones = np.ones(3, dtype=np.float32)
        return gym.wrappers.RescaleAction(env, -ones, ones)

    return DummyVecEnv([thunk])



def _meta_config(meta: dict, where: str) -> tuple[int, bool, SliderConfig]:
    """The hold, the normalisation and the environment config recorded in a train.py metadata file."""
    try:
        hold = meta["config"]["hold"]
        normalized = meta["config"]["normalize"]
        if not isinstance(normalized, bool):
            raise TypeError(f"config.normalize must be true or false, got {normalized!r}")
        if isinstance(hold, bool) or not isinstance(hold, int) or hold < 1:
            raise TypeError(f"config.hold must be a positive integer, got {hold!r}")
        env_config = SliderConfig.from_dict(meta["env_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"model metadata {where!r} is corrupt or incomplete: {exc!r}") from exc
    return hold, normalized, env_config


SHARED_HYPERPARAMETERS = ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef")
"""PPO settings that both the metadata's ``config`` and the SB3 zip's data record."""


def _check_meta_matches_zip(meta: dict, data: dict, json_path: str, zip_path: str) -> None:
    """Refuse metadata that describes another model than the zip (a sidecar copied from another run)."""
    diffs = [f"{k}: metadata {meta['config'][k]!r}, zip {data[k]!r}" for k in SHARED_HYPERPARAMETERS
             if k in meta["config"] and k in data and meta["config"][k] != data[k]]
    if diffs:
        raise ValueError(f"model metadata {json_path!r} does not describe {zip_path!r} ({'; '.join(diffs)})")


def _stats(what: str, normalized: bool | None, candidates: list[Path], data: dict, options: LoadOptions):
    """The VecNormalize statistics of a model, checked against what its files say about normalisation:
    the first of ``candidates`` (JSON before pickle) that exists, or None for a model trained without."""
    found = [p for p in candidates if p.is_file()]
    in_zip = trained_with_vecnormalize(data)
    source = "its metadata says"
    if normalized is None:
        normalized = in_zip if in_zip is not None else bool(found)
        source = "its zip records"
    if in_zip is not None and in_zip != normalized:
        raise ValueError(f"{what}: its metadata says normalize={str(normalized).lower()}, but its zip records that "
                         f"it was trained {'with' if in_zip else 'without'} VecNormalize")
    if not normalized:
        if found:
            raise ValueError(f"{what}: {source} normalize=false, but normalisation statistics {str(found[0])!r} "
                             f"exist; they contradict each other (which one is the model's?)")
        return None
    if not found:
        if not candidates:
            raise ValueError(f"{what} was trained under VecNormalize (its zip records it): give its statistics "
                             f"(--vecnormalize)")
        raise FileNotFoundError(f"{what} was trained with VecNormalize but its statistics file "
                                f"{' or '.join(repr(str(p)) for p in candidates)} does not exist")
    stats = load_vecnormalize(found[0], _observation_venv(), allow_pickle=options.allow_pickle)
    if not stats.norm_obs:
        raise ValueError(f"{what}: its statistics {str(found[0])!r} say norm_obs=false, but the model was trained "
                         f"with normalised observations")
    return stats


def _action_kind(what: str, model, config: SliderConfig) -> str:
    """``"unit"`` for a model acting in ``[-1, 1]^3`` (rescaled to U), ``"physical"`` for one acting in U."""
    space = model.action_space
    if np.array_equal(space.low, -np.ones(3)) and np.array_equal(space.high, np.ones(3)):
        return "unit"
    u = np.asarray(config.u_max, dtype=space.dtype)
    if np.array_equal(space.low, -u) and np.array_equal(space.high, u):
        return "physical"
    raise ValueError(f"{what} acts in {space}, neither [-1, 1]^3 nor U")


def model_layout(path: str | Path) -> str:
    """Which layout :func:`load_policy` reads at ``path``: ``"rl-zoo3"`` (a log folder, or the ``<env>.zip``
    in one), ``"train.py"`` (a zip with its ``.json`` metadata beside it) or ``"sb3"`` (a plain SB3 zip)."""
    p = Path(path)
    if p.is_dir() or (p.suffix == ".zip" and _zoo_params(p) is not None):
        return "rl-zoo3"
    return "train.py" if model_files(p)["json"].is_file() else "sb3"


def load_policy(path: str | Path, name: str | None = None, config: SliderConfig | None = None,
                options: LoadOptions | None = None) -> PPOAgent:
    """Load a PPO model as a :class:`PPOAgent`, running no code from its files (unless ``allow_pickle``).

    ``path`` is one of

    - a model saved by ``train.py``: ``<stem>.zip`` (or the stem) with ``<stem>.json`` beside it, and
      ``<stem>_vecnormalize.json`` if it was trained with normalisation;
    - a plain SB3 zip (no ``.json`` beside it): ``options.hold`` is required, and
      ``options.vecnormalize`` gives its statistics;
    - an rl-zoo3 log folder (``logs/ppo/SliderDock-v0_1/``, or the ``SliderDock-v0.zip`` in it): the
      hold is read from ``SliderDock-v0/config.yml`` (``RepeatAction``'s ``num_repeats`` in
      ``env_wrapper``), the environment from its ``env_kwargs`` (``args.yml``'s, when given, as
      rl-zoo3's enjoy reads them), the statistics from ``SliderDock-v0/vecnormalize.json`` or, with
      ``allow_pickle``, ``vecnormalize.pkl``.

    ``config`` is the evaluation environment's config: where the model records its training
    environment, they must agree on :data:`POLICY_CONFIG_FIELDS` (and the hold on ``options.hold``),
    except on the fields of ``options.ignore_config``. None skips that comparison.

    Raises
    ------
    FileNotFoundError
        If a file the model needs is missing (the message names the path).
    UnsafeModelFileError
        If a file is a pickle (or a zip entry can only be unpickled) and ``allow_pickle`` is off: the
        message says why it is refused and how to convert it.
    ValueError
        If a file cannot be read, or the files contradict each other (normalisation), or the
        evaluation differs from the training on a field the policy depends on (the message names them).
    """
    options = options or LoadOptions()
    p = Path(path)
    if model_layout(p) == "rl-zoo3":
        return _load_zoo(p, name, config, options)
    files = model_files(p)
    if not files["zip"].is_file():
        raise FileNotFoundError(f"PPO model file {str(files['zip'])!r} does not exist (train one with train.py)")
    what = f"model {str(files['zip'])!r}"
    if files["json"].is_file():
        try:
            meta = json.loads(files["json"].read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"model metadata {str(files['json'])!r} is corrupt or incomplete: {exc!r}") from exc
        hold, normalized, trained = _meta_config(meta, str(files["json"]))
        if options.vecnormalize is not None:
            raise ValueError(f"{what} has its own statistics; --vecnormalize is for a plain SB3 zip")
        candidates = [files["vecnormalize"], files["vecnormalize_pkl"]]
    else:
        hold, normalized, trained = None, None, None
        candidates = [] if options.vecnormalize is None else [Path(options.vecnormalize)]
        if options.vecnormalize is not None and not candidates[0].is_file():
            raise FileNotFoundError(f"VecNormalize file {options.vecnormalize!r} does not exist")
    hold = _check_config(what, trained, hold, config, options)
    model, data = load_ppo_zip(files["zip"], allow_pickle=options.allow_pickle)
    if files["json"].is_file():
        _check_meta_matches_zip(meta, data, str(files["json"]), str(files["zip"]))
    stats = _stats(what, normalized, candidates, data, options)
    kind = _action_kind(what, model, trained or config or SliderConfig())
    return PPOAgent(model, stats, hold=hold, name=name or files["zip"].stem, action_kind=kind)


def load_shipped(name: str, options: LoadOptions | None = None, config: SliderConfig | None = None) -> PPOAgent:
    """One of the policies shipped with the package, by agent name (:data:`SHIPPED_MODELS`)."""
    if name not in SHIPPED_MODELS:
        raise ValueError(f"unknown shipped model {name!r}; choose from {list(SHIPPED_MODELS)}")
    return load_policy(models_dir() / SHIPPED_MODELS[name], name=name, config=config, options=options)


# rl-zoo3's log folders: logs/<algo>/<env>_<n>/<env>.zip, with <env>/config.yml (the hyperparameters),
# <env>/args.yml (the command line) and <env>/vecnormalize.pkl; both yml files are PyYAML dumps of OrderedDicts.

def _zoo_params(p: Path) -> Path | None:
    """The ``<env>/`` folder of an rl-zoo3 run given its folder or its ``<env>.zip``, or None."""
    if p.suffix == ".zip":
        folder = p.with_suffix("")
        return folder if (folder / "config.yml").is_file() else None
    found = sorted(d for d in p.iterdir() if d.is_dir() and (d / "config.yml").is_file()
                   and d.with_name(d.name + ".zip").is_file()) if p.is_dir() else []
    if len(found) != 1:
        raise FileNotFoundError(f"{str(p)!r} is not an rl-zoo3 log folder (one <env>.zip with <env>/config.yml "
                                f"beside it), found {[str(d) for d in found]}")
    return found[0]


def _read_yaml(path: Path, allow_pickle: bool) -> Any:
    """A yml file of rl-zoo3: PyYAML's safe loader, plus the OrderedDicts and tuples rl-zoo3 writes
    (as plain dicts and tuples); any other Python tag is refused unless ``allow_pickle``."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def ordered(loader, node):
        pairs = loader.construct_sequence(node.value[0], deep=True) if node.value else []
        return {k: v for k, v in pairs}

    Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered)
    Loader.add_constructor("tag:yaml.org,2002:python/tuple",
                           lambda loader, node: tuple(loader.construct_sequence(node, deep=True)))
    try:
        return yaml.load(path.read_text(), Loader=yaml.UnsafeLoader if allow_pickle else Loader)  # noqa: S506
    except yaml.constructor.ConstructorError as exc:
        raise UnsafeModelFileError(f"{str(path)!r} holds a Python object tag ({exc.problem}); {PICKLE_HELP}") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{str(path)!r} cannot be read as YAML: {exc}") from exc


def _literal(text: Any, where: str) -> Any:
    """A hyperparameter rl-zoo3 stores as Python source (``"{'norm_obs': True}"``, ``"dict(a=1)"``): read as a
    literal, without evaluating it."""
    if not isinstance(text, str):
        return text
    try:
        node = ast.parse(text, mode="eval").body
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" \
                and not node.args:
            return {kw.arg: ast.literal_eval(kw.value) for kw in node.keywords}
        return ast.literal_eval(node)
    except (SyntaxError, ValueError) as exc:
        raise ValueError(f"{where} is {text!r}, which is not a literal") from exc


_STACK_WRAPPERS = {"shields.ShieldWrapper", "shields.wrapper.ShieldWrapper", "gymnasium.wrappers.RescaleAction",
                   "gymnasium.wrappers.transform_action.RescaleAction", "gymnasium.wrappers.RepeatAction",
                   "gymnasium.wrappers.stateful_action.RepeatAction"}


def _load_zoo(p: Path, name: str | None, config: SliderConfig | None, options: LoadOptions) -> PPOAgent:
    params = _zoo_params(p)
    zip_path = params.with_name(params.name + ".zip")
    what = f"rl-zoo3 model {str(zip_path)!r}"
    if options.vecnormalize is not None:
        raise ValueError(f"{what} has its own statistics ({str(params)!r}); --vecnormalize is for a plain SB3 zip")
    hyper = _read_yaml(params / "config.yml", options.allow_pickle)
    args = _read_yaml(params / "args.yml", options.allow_pickle) if (params / "args.yml").is_file() else {}
    if not isinstance(hyper, dict) or not isinstance(args, dict):
        raise ValueError(f"{str(params)!r}: config.yml and args.yml must be mappings")
    if args.get("env", params.name) != params.name:
        raise ValueError(f"{str(params / 'args.yml')!r} is for env {args.get('env')!r}, not {params.name!r}")
    if hyper.get("frame_stack"):
        raise ValueError(f"{what} was trained with frame_stack={hyper['frame_stack']}, which evaluation does not stack")
    env_kwargs = dict(_literal(hyper.get("env_kwargs") or {}, f"{params / 'config.yml'} env_kwargs"))
    if args.get("env_kwargs") is not None:
        env_kwargs = dict(args["env_kwargs"])  # rl-zoo3's precedence: the training command's over config.yml's
    hold = int(env_kwargs.pop("hold", 1))
    wrappers = _literal(hyper.get("env_wrapper") or [], f"{params / 'config.yml'} env_wrapper")
    for w in wrappers if isinstance(wrappers, list) else [wrappers]:
        (wname, wkwargs), = (w.items() if isinstance(w, dict) else [(w, {})])
        if wname not in _STACK_WRAPPERS:
            raise ValueError(f"{what} was trained with the wrapper {wname!r}; evaluation rebuilds only "
                             f"SliderDock-v0 -> ShieldWrapper -> RepeatAction(hold) -> RescaleAction")
        if wname.endswith("RepeatAction"):
            hold *= int((wkwargs or {})["num_repeats"])
        if wname.endswith("RescaleAction") and (float((wkwargs or {}).get("min_action", 0)) != -1.0
                                                or float((wkwargs or {}).get("max_action", 0)) != 1.0):
            raise ValueError(f"{what} was trained with RescaleAction({wkwargs}); evaluation rescales [-1, 1]^3")
    try:
        trained = SliderConfig.from_dict(env_kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: its env_kwargs {env_kwargs} are not SliderDock-v0's: {exc}") from exc
    normalize = _literal(hyper.get("normalize", False), f"{params / 'config.yml'} normalize")
    if isinstance(normalize, dict):
        normalize = bool(normalize.get("norm_obs", True))
    if not isinstance(normalize, bool):
        raise ValueError(f"{str(params / 'config.yml')!r}: normalize is {normalize!r}, not a bool or a dict")
    hold = _check_config(what, trained, hold, config, options)
    model, data = load_ppo_zip(zip_path, allow_pickle=options.allow_pickle)
    stats = _stats(what, normalize, [params / "vecnormalize.json", params / "vecnormalize.pkl"], data, options)
    kind = _action_kind(what, model, trained)
    return PPOAgent(model, stats, hold=hold, name=name or (p.name if p.is_dir() else params.parent.name),
                    action_kind=kind)
