"""Suite-wide guards."""

import gymnasium
import pytest

_TIME_LIMIT = gymnasium.wrappers.TimeLimit


@pytest.fixture(autouse=True)
def _gymnasium_is_not_patched():
    """No test leaves Gymnasium patched for the tests after it in the same worker: importing ``rl_zoo3``
    replaces ``TimeLimit`` process-wide (``rl_zoo3.gym_patches``), whose subclass adds
    ``info["TimeLimit.truncated"]`` to every stack that ``gym.make`` builds."""
    yield
    assert gymnasium.wrappers.TimeLimit is _TIME_LIMIT, "a test left gymnasium.wrappers.TimeLimit patched"
    assert getattr(gymnasium.envs.registration, "TimeLimit", _TIME_LIMIT) is _TIME_LIMIT, (
        "a test left gym.make's TimeLimit patched")
