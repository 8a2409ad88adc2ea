import pytest
import torch as th
from stable_baselines3.common.logger import configure


def pytest_configure(config: pytest.Config) -> None:
    # One thread: several times faster than two on the 2-core CI machine
    th.set_num_threads(1)


@pytest.fixture
def silent_logger():
    """An SB3 logger that keeps values in memory only, for calling ``train()`` directly."""
    return configure(folder=None, format_strings=[])
