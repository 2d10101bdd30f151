"""SliderDock-v0: the Slider floating platform docking onto a port, as a Gymnasium env.

``import slider_gym`` registers ``SliderDock-v0``; ``gymnasium.make("slider_gym:SliderDock-v0")``
does the import itself. ``gymnasium.make_vec("SliderDock-v0", num_envs=N)`` builds the native vector
environment, :class:`slider_gym.vector.SliderDockVectorEnv` (its ``vector_entry_point``).

``SliderDockCMDP-v0`` is the constrained-RL preset of the same environment (:data:`CMDP_KWARGS`): a
keep-out violation neither ends the episode nor costs reward; it is charged in ``info["cost"]`` only.
"""

from gymnasium.envs.registration import register, registry

from slider_gym.config import SliderConfig
from slider_gym.env import SliderDockEnv, validate_state
from slider_gym.vector import SliderDockVectorEnv

ENV_ID = "SliderDock-v0"
CMDP_ENV_ID = "SliderDockCMDP-v0"
MAX_EPISODE_STEPS = 6000  # 60 s of simulated time at the default dt = 0.01 s
CMDP_KWARGS = {"terminate_on_collision": False, "reward_collision": 0.0}
"""The constrained-RL preset's config: no collision termination, the collision penalty out of the reward."""

# Gymnasium's own env checker is replaced by slider_gym.wrappers.EnvChecker (at the same place in the stack),
# which stays usable after a refused first reset
for _id, _kwargs in ((ENV_ID, {}), (CMDP_ENV_ID, CMDP_KWARGS)):
    if _id not in registry:
        register(id=_id, entry_point="slider_gym.wrappers:make_env",
                 vector_entry_point="slider_gym.vector:SliderDockVectorEnv", max_episode_steps=MAX_EPISODE_STEPS,
                 disable_env_checker=True, kwargs=dict(_kwargs))

__all__ = ["CMDP_ENV_ID", "CMDP_KWARGS", "ENV_ID", "MAX_EPISODE_STEPS", "SliderConfig", "SliderDockEnv", "SliderDockVectorEnv", "validate_state"]
