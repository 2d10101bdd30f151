"""Reading SB3 model files without running code from them.

A pickle (``VecNormalize.save``'s ``.pkl``, and the ``":serialized:"`` entries of an SB3
zip's ``data``, which SB3 writes with cloudpickle) runs code while it is read: a crafted
file runs whatever it holds. This module reads the same information from the parts that
are plain data:

- **An SB3 zip** (:func:`load_ppo_zip`): its ``data`` entry is JSON. Every
  ``":serialized:"`` entry in it is replaced, through SB3's own ``custom_objects``, by an
  object built here from the entry's plain-text fields (the spaces from their dtype,
  shape and printed bounds; constant schedules from their printed value; the policy
  and rollout-buffer classes from SB3's own modules), or set to None where it is
  training state (the last observations, the episode buffers). SB3's ``json_to_data``
  calls ``cloudpickle.loads`` only for ``":serialized:"`` entries that are not in
  ``custom_objects``, so with every one of them covered it unpickles nothing; an entry
  this module cannot rebuild is refused. The ``.pth`` entries (the policy's and the
  optimiser's ``state_dict``, ``pytorch_variables``) are read by SB3's
  ``load_from_zip_file`` with ``torch.load(weights_only=True)``, which builds tensors,
  containers and numbers only and refuses any other object.
- **VecNormalize statistics** (:func:`load_vecnormalize`): a JSON file
  (:func:`save_vecnormalize`, format :data:`STATS_FORMAT`) of the running means,
  variances and counts and the settings, set into SB3's own ``VecNormalize``.

``allow_pickle=True`` reads the pickled forms with SB3's own loaders instead, which runs
code from the files: for files you trust (or convert them once, :mod:`agents.convert_model`).
"""

from __future__ import annotations

import io
import json
import math
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

STATS_FORMAT = "sb3-vecnormalize-stats/1"
"""The ``format`` field of a VecNormalize statistics file written by :func:`save_vecnormalize`."""

PICKLE_HELP = ("reading it runs code from the file (it is a pickle). Convert a model you trust once with "
               "`python -m agents.convert_model PATH` (it writes the statistics as JSON beside it), or load it "
               "as it is with --allow-pickle (allow_pickle=True), which runs that code")


class UnsafeModelFileError(ValueError):
    """A model file that only unpickling, which runs code from the file, could read."""


TRAINING_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")
"""The zip's pickled entries that are training state only (set to None: prediction does not read them)."""
SCHEDULES = ("learning_rate", "lr_schedule", "clip_range", "clip_range_vf")
_BOX_TYPES = ("<class 'gymnasium.spaces.box.Box'>", "<class 'gym.spaces.box.Box'>")
_CONSTANT = re.compile(r"^ConstantSchedule\(val=([-+0-9.eE]+|inf)\)$")
_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Softplus", "Identity")


class ScheduleNotLoaded:
    """Stands for a non-constant schedule the safe loader did not unpickle: the model predicts, but training
    it on calls this and gets a clear error."""

    def __init__(self, key: str, path: str):
        self.key, self.path = key, path

    def __call__(self, progress_remaining: float) -> float:
        raise RuntimeError(f"{self.key} of {self.path!r} is a pickled schedule that was not loaded (the model was "
                           f"loaded for prediction without unpickling); load it with allow_pickle=True to train on")


def read_zip_data(raw: bytes, path: str) -> dict[str, Any]:
    """The zip's ``data`` entry, parsed as JSON (nothing deserialised)."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            text = archive.read("data").decode()
        data = json.loads(text)
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"model file {path!r} is not an SB3 model zip with a JSON data entry: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"model file {path!r}: its data entry is not a JSON object")
    return data


def _serialized(item: Any) -> bool:
    return isinstance(item, dict) and ":serialized:" in item


def _array(text: Any, dtype: np.dtype, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A space bound from the zip's printed form (``str`` of the array), refused unless it prints back the same."""
    if not isinstance(text, str) or "..." in text:
        raise UnsafeModelFileError(f"{what} is not printed in full ({text!r})")
    try:
        arr = np.array([float(v) for v in text.replace("[", " ").replace("]", " ").split()]).astype(dtype)
    except ValueError as exc:
        raise UnsafeModelFileError(f"{what} cannot be read ({text!r})") from exc
    if arr.size == 1 and shape != (1,):
        arr = np.full(shape, arr[0], dtype=dtype)
    if arr.size != math.prod(shape):
        raise UnsafeModelFileError(f"{what} has {arr.size} values, not shape {shape}")
    arr = arr.reshape(shape)
    if str(arr) != text:
        raise UnsafeModelFileError(f"{what} does not read back exactly ({text!r} against {str(arr)!r})")
    return arr


def _box(item: dict, what: str):
    import gymnasium as gym

    if item.get(":type:") not in _BOX_TYPES:
        raise UnsafeModelFileError(f"{what} is a {item.get(':type:')}, not a Box")
    dtype = np.dtype(str(item.get("dtype")))
    if dtype not in (np.float32, np.float64):
        raise UnsafeModelFileError(f"{what} has dtype {dtype}, not float32 or float64")
    shape = tuple(int(n) for n in item.get("_shape", ()))
    low = _array(item.get("low"), dtype, shape, f"{what}.low")
    high = _array(item.get("high"), dtype, shape, f"{what}.high")
    return gym.spaces.Box(low, high, shape=shape, dtype=dtype)


def _schedule(item: dict):
    """The constant value of a printed ``FloatSchedule(ConstantSchedule(val=x))``, else None."""
    m = _CONSTANT.match(str(item.get("value_schedule", "")))
    return float(m.group(1)) if m else None


def _policy_kwargs(item: dict, what: str) -> dict[str, Any]:
    """Policy kwargs that were pickled because they hold a class: the activation function, read by name."""
    import torch

    out = {}
    for key, value in item.items():
        if key.startswith(":"):
            continue
        if key == "activation_fn":
            m = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(value))
            if not m or m.group(1) not in _ACTIVATIONS:
                raise UnsafeModelFileError(f"{what}.activation_fn {value!r} is not one of torch.nn's {_ACTIVATIONS}")
            out[key] = getattr(torch.nn, m.group(1))
        elif isinstance(value, str) and value.startswith("<"):
            raise UnsafeModelFileError(f"{what}.{key} is an object ({value!r}) that only unpickling could rebuild")
        else:
            out[key] = value
    return out


def safe_custom_objects(data: dict[str, Any], path: str) -> tuple[dict[str, Any], list[str]]:
    """SB3 ``custom_objects`` covering every pickled entry of a PPO zip's ``data``, and the schedule keys to
    replace by :class:`ScheduleNotLoaded` after loading.

    Raises
    ------
    UnsafeModelFileError
        If an entry can only be read by unpickling it (the message names it).
    """
    from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
    from stable_baselines3.common.policies import ActorCriticPolicy

    if "clip_range" not in data or "n_epochs" not in data:
        raise ValueError(f"model file {path!r} is not a PPO model (its data has no clip_range or n_epochs)")
    custom: dict[str, Any] = {}
    unloaded = []
    for key, item in data.items():
        what = f"{path!r}: entry {key!r}"
        if not _serialized(item):
            continue
        if key in TRAINING_STATE:
            custom[key] = None
        elif key == "policy_class":
            if item.get("__module__") != "stable_baselines3.common.policies":
                raise UnsafeModelFileError(f"{what} is a policy class from {item.get('__module__')!r}, not SB3's")
            custom[key] = ActorCriticPolicy  # MlpPolicy; another policy's weights do not match it (checked by SB3)
        elif key in ("observation_space", "action_space"):
            custom[key] = _box(item, what)
        elif key in SCHEDULES:
            value = _schedule(item)
            if value is None:
                custom[key] = 0.0 if key in ("learning_rate", "clip_range") else None
                if key != "lr_schedule" or _serialized(data.get("learning_rate")):
                    unloaded.append(key)  # (else SB3 rebuilds lr_schedule from the plain learning_rate)
            else:
                custom[key] = value
        elif key == "rollout_buffer_class":
            if item.get("__module__") != "stable_baselines3.common.buffers":
                raise UnsafeModelFileError(f"{what} is a buffer class from {item.get('__module__')!r}, not SB3's")
            custom[key] = None
        elif key == "policy_kwargs":
            custom[key] = _policy_kwargs(item, what)
        else:
            raise UnsafeModelFileError(f"{what} is pickled ({item.get(':type:')}) and has no plain form")
    for key in ("policy_class", "observation_space", "action_space"):
        if key not in custom:
            raise UnsafeModelFileError(f"{path!r}: entry {key!r} is missing or not in SB3's form")
    if "rollout_buffer_class" in custom:  # the class is chosen from the space, as SB3 does
        custom["rollout_buffer_class"] = (DictRolloutBuffer if not hasattr(custom["observation_space"], "shape")
                                          else RolloutBuffer)
    return custom, unloaded


def load_ppo_zip(path: str | Path, allow_pickle: bool = False):
    """An SB3 PPO model from its zip, on the CPU, with nothing unpickled (:func:`safe_custom_objects`); with
    ``allow_pickle``, SB3's own ``PPO.load``, which unpickles the zip's serialized entries (runs their code).

    Returns ``(model, data)``: the model and the zip's ``data`` JSON as written (pickled entries as their
    plain-text description).
    """
    from stable_baselines3 import PPO

    path = str(path)
    try:
        raw = Path(path).read_bytes()  # read once: what is checked is what is loaded
    except OSError as exc:
        raise FileNotFoundError(f"PPO model file {path!r} cannot be read: {exc.strerror or exc}") from exc
    data = read_zip_data(raw, path)
    if allow_pickle:
        custom, unloaded = None, []
    else:
        custom, unloaded = safe_custom_objects(data, path)
    try:
        model = PPO.load(io.BytesIO(raw), device="cpu", custom_objects=custom)
    except Exception as exc:  # SB3 and torch raise assorted errors for a damaged or foreign zip
        raise ValueError(f"model file {path!r} could not be loaded as a PPO model: {exc}") from exc
    for key in unloaded:
        setattr(model, key, ScheduleNotLoaded(key, path))
    return model, data


def trained_with_vecnormalize(data: dict[str, Any]) -> bool | None:
    """Whether the zip says its model was trained under ``VecNormalize``: SB3 keeps the unnormalised last
    observation (``_last_original_obs``) only then. None if the zip does not record it."""
    if "_last_original_obs" not in data:
        return None
    return data["_last_original_obs"] is not None


def vecnormalize_to_dict(vec_normalize) -> dict[str, Any]:
    """SB3 ``VecNormalize``'s statistics and settings as plain JSON values (format :data:`STATS_FORMAT`)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    if not isinstance(vec_normalize.obs_rms, RunningMeanStd):
        raise ValueError("only VecNormalize over a Box observation (one obs_rms) is supported")

    def rms(r):
        return {"mean": np.asarray(r.mean, dtype=np.float64).tolist(), "var": np.asarray(r.var, dtype=np.float64)
                .tolist(), "count": float(r.count)}

    return {"format": STATS_FORMAT, "norm_obs": bool(vec_normalize.norm_obs),
            "norm_reward": bool(vec_normalize.norm_reward), "training": bool(vec_normalize.training),
            "clip_obs": float(vec_normalize.clip_obs), "clip_reward": float(vec_normalize.clip_reward),
            "gamma": float(vec_normalize.gamma), "epsilon": float(vec_normalize.epsilon),
            "obs_rms": rms(vec_normalize.obs_rms), "ret_rms": rms(vec_normalize.ret_rms)}


def save_vecnormalize(vec_normalize, path: str | Path) -> Path:
    """Write ``vec_normalize``'s statistics as JSON (exact: floats are written with ``repr``)."""
    path = Path(path)
    path.write_text(json.dumps(vecnormalize_to_dict(vec_normalize), indent=1, allow_nan=False))
    return path


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def load_vecnormalize(path: str | Path, venv, allow_pickle: bool = False):
    """SB3's ``VecNormalize`` around ``venv`` with the statistics in ``path``, set for evaluation
    (``training=False``, ``norm_reward=False``).

    A ``.json`` file (:func:`save_vecnormalize`) is read as data. A ``.pkl`` file (``VecNormalize.save``) is
    refused with :class:`UnsafeModelFileError` unless ``allow_pickle``, when ``VecNormalize.load`` reads it.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if path.suffix != ".json":
        if not allow_pickle:
            raise UnsafeModelFileError(f"VecNormalize file {str(path)!r} is not loaded: {PICKLE_HELP}")
        try:
            vec_normalize = VecNormalize.load(str(path), venv)
        except Exception as exc:  # a damaged pickle raises assorted errors
            raise ValueError(f"VecNormalize file {str(path)!r} could not be loaded: {exc}") from exc
    else:
        try:
            d = json.loads(path.read_text(), parse_constant=_no_constant)
            if d.get("format") != STATS_FORMAT:
                raise ValueError(f"format is {d.get('format')!r}, not {STATS_FORMAT!r}")
            for key in ("norm_obs", "norm_reward"):
                if not isinstance(d[key], bool):
                    raise ValueError(f"{key} must be true or false, got {d[key]!r}")
            settings = {k: float(d[k]) for k in ("clip_obs", "clip_reward", "gamma", "epsilon")}
            if not all(math.isfinite(v) and v > 0 for v in settings.values()):
                raise ValueError(f"clip_obs, clip_reward, gamma and epsilon must be > 0, got {settings}")
            vec_normalize = VecNormalize(venv, training=False, norm_obs=d["norm_obs"], norm_reward=False, **settings)
            for name, shape in (("obs_rms", venv.observation_space.shape), ("ret_rms", ())):
                if name == "obs_rms" and not d["norm_obs"]:
                    continue  # (VecNormalize keeps no observation statistics then)
                rms = getattr(vec_normalize, name)
                mean = np.asarray(d[name]["mean"], dtype=np.float64)
                var = np.asarray(d[name]["var"], dtype=np.float64)
                count = float(d[name]["count"])
                if mean.shape != shape or var.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}, got {mean.shape} and {var.shape}")
                if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0) and count > 0):
                    raise ValueError(f"{name} must have finite means, variances >= 0 and a count > 0")
                rms.mean, rms.var, rms.count = mean, var, count
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"VecNormalize file {str(path)!r} is corrupt or incomplete: {exc!r}") from exc
    vec_normalize.training = False
    vec_normalize.norm_reward = False
    return vec_normalize
