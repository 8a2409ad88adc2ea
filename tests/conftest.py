import os

import pytest
import torch as th
from stable_baselines3.common.logger import configure

# The quantile loss stays eager in the suite (torch.compile costs about 20 s per new shape on a cold
# cache); tests/test_quantile.py checks the compiled loss, the default outside the tests, on its own.
os.environ.setdefault("SB3_DSAC_COMPILE", "0")


def pytest_configure(config: pytest.Config) -> None:
    # One thread: several times faster than two on the 2-core CI machine
    th.set_num_threads(1)


@pytest.fixture
def silent_logger():
    """An SB3 logger that keeps values in memory only, for calling ``train()`` directly."""
    return configure(folder=None, format_strings=[])
