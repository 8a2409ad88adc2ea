import os
import shutil
import tempfile

import pytest
import torch as th
from stable_baselines3.common.logger import configure

# The quantile loss stays eager in the suite (torch.compile costs about 20 s per new shape on a cold
# cache); tests/test_quantile.py checks the compiled loss, the default outside the tests, on its own.
os.environ.setdefault("SB3_DSAC_COMPILE", "0")
# SB3 makes a folder in the temporary directory for every logger configured without one (each learn() without
# tensorboard_log): the suite's several hundred go into one folder, removed at the end (subprocesses inherit it)
_LOGDIR = None if "SB3_LOGDIR" in os.environ else tempfile.mkdtemp(prefix="sb3-dsac-tests-")
if _LOGDIR is not None:
    os.environ["SB3_LOGDIR"] = _LOGDIR


def pytest_configure(config: pytest.Config) -> None:
    # One thread: several times faster than two on the 2-core CI machine
    th.set_num_threads(1)


def pytest_unconfigure(config: pytest.Config) -> None:
    if _LOGDIR is not None:
        shutil.rmtree(_LOGDIR, ignore_errors=True)


@pytest.fixture
def silent_logger():
    """An SB3 logger that keeps values in memory only, for calling ``train()`` directly."""
    return configure(folder=None, format_strings=[])
