"""What the grid tests share: a grid point's run folder, and what makes a resumed run the run that never stopped."""

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file


def run_folder(folder: Path, variant: str, seed: int, env_id: str = "Pendulum-v1") -> Path:
    """The rl-zoo3 run folder of a DSAC grid point (``zoo_scripts.grid.run_dir``)."""
    return folder / env_id / variant / f"seed{seed}" / "dsac" / f"{env_id}_1"


def outcome(run: Path, env_id: str = "Pendulum-v1") -> dict[str, Any]:
    """A finished run's every evaluation, its steps and updates, and its final policy's tensors."""
    evaluations = np.load(run / "evaluations.npz")
    data, params, _ = load_from_zip_file(run / f"{env_id}.zip")
    return dict(
        evaluations={name: evaluations[name] for name in ("timesteps", "results", "ep_lengths")},
        steps=(data["num_timesteps"], data["_n_updates"]),
        policy=params["policy"],
    )


def assert_same_run(resumed: dict[str, Any], uninterrupted: dict[str, Any]) -> None:
    """The same evaluations (before the checkpoint and after it), steps, updates and final networks, bit for bit."""
    for name, values in uninterrupted["evaluations"].items():
        assert np.array_equal(resumed["evaluations"][name], values), name
    assert resumed["steps"] == uninterrupted["steps"]
    assert resumed["policy"].keys() == uninterrupted["policy"].keys()
    assert all(th.equal(resumed["policy"][key], value) for key, value in uninterrupted["policy"].items())
