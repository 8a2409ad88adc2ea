"""
What a run needs besides its model and replay buffer to continue exactly as if it had never stopped.

A checkpoint of ``grid_point`` saves, next to ``model.zip`` and ``replay_buffer.pkl``, ``run_state.pkl``:

- the global random generators (torch's, CUDA's where there is a GPU, NumPy's, ``random``'s): the actor samples
  its actions from torch's (CUDA's on a GPU) and SB3's replay buffer samples its batches from NumPy's; and the
  model's action space's, which draws the actions before ``learning_starts``;
- every env of the training and of the evaluation VecEnv, layer by layer from the VecEnv wrappers down to the
  unwrapped env: the plain data of each layer (``TimeLimit``'s elapsed steps, ``Monitor``'s episode counters,
  ``OrderEnforcing``'s reset flag, the env's own state and ``np_random``, a DummyVecEnv's buffers and its seeds
  still to apply) and a MuJoCo env's whole ``MjData`` (positions, velocities, the solver's warm start and the
  derived quantities its next reward reads, such as the bodies' centres of mass);
- the length of each training env's ``Monitor`` log: the process that stopped after the checkpoint logged
  episodes that the resumed run plays again, and the resume cuts the log back to the checkpoint's episodes;
- with gSDE, the policy's noise matrices: SB3 draws them at the start of every rollout, just before the
  checkpoint is taken, so a resumed run's first rollout would draw others (from the generator as it was after
  that draw) and explore differently.

Saved at the start of a rollout and restored just before ``learn()`` continues (the gSDE noise matrices and
torch's generators again at the resumed run's first rollout start, by :class:`RestoreGsdeNoise`, once SB3 has
drawn its own), the run takes the same actions, gets the same observations and rewards, samples the same
batches and evaluates on the same episodes as the run that did not stop.
"""

import copy
import os
import pickle
import random
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

#: A checkpoint's file with this module's state, written before ``model.zip`` (which marks a complete checkpoint)
RUN_STATE = "run_state.pkl"

#: The attributes of SB3's gSDE distribution that hold the noise matrices it explores with
_GSDE_NOISE = ("exploration_mat", "exploration_matrices")

_SCALARS = (type(None), bool, int, float, str, np.ndarray, np.generic, np.random.Generator, RunningMeanStd)


def _is_data(value: Any) -> bool:
    """Whether ``value`` is state to carry over: scalars, arrays, generators and containers of them only."""
    if isinstance(value, _SCALARS):
        return True
    if isinstance(value, (list, tuple, deque)):
        return all(_is_data(item) for item in value)
    if isinstance(value, dict):
        return all(isinstance(key, (str, int)) and _is_data(item) for key, item in value.items())
    return False


def _layers(env: Any) -> list[Any]:
    """A gymnasium env's wrappers, outermost first, down to the unwrapped env."""
    layers = [env]
    while hasattr(layers[-1], "env"):
        layers.append(layers[-1].env)
    return layers


def _layer_state(layer: Any) -> dict[str, Any]:
    state = {key: copy.deepcopy(value) for key, value in vars(layer).items() if _is_data(value)}
    data = getattr(layer, "data", None)
    if type(data).__name__ == "MjData":
        state["data"] = copy.copy(data)
    return state


def _set_layer_state(layer: Any, state: dict[str, Any]) -> None:
    for key, value in state.items():
        if key == "data" and type(value).__name__ == "MjData":
            import mujoco

            mujoco.mj_copyData(layer.data, layer.model, value)
        else:
            setattr(layer, key, copy.deepcopy(value))


def _vec_layers(venv: VecEnv) -> list[Any]:
    """A VecEnv's wrappers, outermost first, down to the DummyVecEnv that holds the envs."""
    layers = [venv]
    while isinstance(layers[-1], VecEnvWrapper):
        layers.append(layers[-1].venv)
    if not isinstance(layers[-1], DummyVecEnv):
        raise TypeError(f"an exact resume needs a DummyVecEnv (its envs in this process), got {type(layers[-1]).__name__}")
    return layers


def vec_env_state(venv: VecEnv) -> list[dict[str, Any]]:
    """The state of a VecEnv: each VecEnv layer's, then each env's layers (see the module docstring)."""
    layers = _vec_layers(venv)
    states = [dict(layer=type(layer).__name__, state=_layer_state(layer)) for layer in layers]
    for env in layers[-1].envs:
        wrappers = _layers(env)
        states.append(dict(layer=[type(e).__name__ for e in wrappers], state=[_layer_state(e) for e in wrappers]))
    return states


def set_vec_env_state(venv: VecEnv, states: list[dict[str, Any]]) -> None:
    """Put back what :func:`vec_env_state` saved into a VecEnv built the same way."""
    layers = _vec_layers(venv)
    envs = layers[-1].envs
    if len(states) != len(layers) + len(envs):
        raise ValueError(f"the saved VecEnv has {len(states)} layers and envs, this one {len(layers) + len(envs)}")
    for layer, saved in zip(layers, states, strict=False):  # the envs' states follow
        if saved["layer"] != type(layer).__name__:
            raise ValueError(f"the saved VecEnv layer is a {saved['layer']}, this one a {type(layer).__name__}")
        _set_layer_state(layer, saved["state"])
    for env, saved in zip(envs, states[len(layers) :], strict=True):
        wrappers = _layers(env)
        names = [type(e).__name__ for e in wrappers]
        if saved["layer"] != names:
            raise ValueError(f"the saved env is wrapped as {saved['layer']}, this one as {names}")
        for e, state in zip(wrappers, saved["state"], strict=True):
            _set_layer_state(e, state)


def _monitor_logs(venv: VecEnv) -> list[Any]:
    """The open log file of each env's ``Monitor`` that writes one, in the order of the envs."""
    from stable_baselines3.common.monitor import Monitor

    layers = (layer for env in _vec_layers(venv)[-1].envs for layer in _layers(env))
    return [layer.results_writer.file_handler for layer in layers if isinstance(layer, Monitor) and layer.results_writer]


def _size(log: Any) -> int:
    """The size in bytes of an open log file, flushed first."""
    log.flush()
    return os.fstat(log.fileno()).st_size


def monitor_log_sizes(venv: VecEnv) -> list[int]:
    """The size in bytes of each Monitor log of ``venv``."""
    return [_size(log) for log in _monitor_logs(venv)]


def trim_monitor_logs(venv: VecEnv, sizes: list[int]) -> None:
    """Cut each Monitor log of ``venv`` (which a resumed run appends to) back to its size at the checkpoint."""
    logs = _monitor_logs(venv)
    if len(logs) != len(sizes):
        raise ValueError(f"the checkpoint recorded {len(sizes)} Monitor logs, this run writes {len(logs)}")
    for log, size in zip(logs, sizes, strict=True):
        if _size(log) > size:
            os.truncate(log.name, size)  # the log is opened to append: its next line goes to the new end


def torch_generators() -> dict[str, Any]:
    """torch's generator state, and CUDA's (one per GPU) where there is a GPU (else None)."""
    return dict(torch=th.get_rng_state(), cuda=th.cuda.get_rng_state_all() if th.cuda.is_available() else None)


def set_torch_generators(state: dict[str, Any]) -> None:
    """
    Put back what :func:`torch_generators` returned. CUDA's are left as they are where the state has none (saved
    without a GPU) or this machine has no GPU; GPUs beyond the saved ones keep theirs, saved ones beyond this
    machine's are dropped.
    """
    th.set_rng_state(state["torch"])
    if state.get("cuda") is not None and th.cuda.is_available():
        for device, generator in enumerate(state["cuda"][: th.cuda.device_count()]):
            th.cuda.set_rng_state(generator, device)


def _gsde_distributions(model: BaseAlgorithm) -> list[StateDependentNoiseDistribution]:
    """The gSDE action distributions of ``model``'s policy (the actor's, for SAC, TQC and DSAC), in module order."""
    return [
        module.action_dist
        for module in model.policy.modules()
        if isinstance(getattr(module, "action_dist", None), StateDependentNoiseDistribution)
    ]


def gsde_noise(model: BaseAlgorithm) -> list[dict[str, th.Tensor]]:
    """The noise matrices that each gSDE distribution of ``model`` explores with now (none without gSDE)."""
    return [{name: getattr(dist, name).detach().cpu() for name in _GSDE_NOISE} for dist in _gsde_distributions(model)]


class RestoreGsdeNoise(BaseCallback):
    """
    Puts back, at the first rollout start of a resumed run, the gSDE noise matrices of its checkpoint and torch's
    generators as they were then: SB3 has just drawn new matrices (before any callback's ``on_rollout_start``),
    from the generators :func:`restore_run_state` set. Put it before the callback that writes checkpoints, so that a
    checkpoint asked for at that rollout start saves what the run explores with.

    :param noise: what :func:`gsde_noise` returned at the checkpoint (nothing to put back when empty)
    :param generators: what :func:`torch_generators` returned at the checkpoint
    """

    def __init__(self, noise: list[dict[str, th.Tensor]], generators: dict[str, Any]):
        super().__init__()
        self.noise, self.generators = noise, generators

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.noise:
            distributions = _gsde_distributions(self.model)
            if len(distributions) != len(self.noise):
                raise ValueError(
                    f"the checkpoint holds noise for {len(self.noise)} gSDE distributions, the model has {len(distributions)}"
                )
            for dist, saved in zip(distributions, self.noise, strict=True):
                for name in _GSDE_NOISE:
                    setattr(dist, name, saved[name].to(getattr(dist, name).device))
            set_torch_generators(self.generators)
            self.noise = []


def save_run_state(path: Path, model: BaseAlgorithm, eval_env: VecEnv | None) -> None:
    """Write the random generators' state and the envs' of ``model`` and of ``eval_env`` to ``path``."""
    state = dict(
        num_timesteps=model.num_timesteps,
        **torch_generators(),
        numpy=np.random.get_state(),
        random=random.getstate(),
        action_space=model.action_space,  # its generator draws the actions before learning_starts
        train_env=vec_env_state(model.get_env()),
        eval_env=None if eval_env is None else vec_env_state(eval_env),
        monitor_logs=monitor_log_sizes(model.get_env()),
        gsde_noise=gsde_noise(model),
    )
    path.write_bytes(pickle.dumps(state))


def restore_run_state(path: Path, model: BaseAlgorithm, eval_env: VecEnv | None) -> RestoreGsdeNoise:
    """
    Put back what :func:`save_run_state` wrote into ``model`` (loaded from the same checkpoint, which
    reseeded every generator) and ``eval_env``: call it last before ``learn()``, and pass ``learn()`` the
    :class:`RestoreGsdeNoise` it returns, which puts back the rest at the first rollout start (nothing without
    gSDE, or from a checkpoint written before it kept the noise matrices).
    """
    state = pickle.loads(path.read_bytes())
    if state["num_timesteps"] != model.num_timesteps:
        raise ValueError(f"{path} holds the run at step {state['num_timesteps']}, its model is at {model.num_timesteps}")
    set_vec_env_state(model.get_env(), state["train_env"])
    if "monitor_logs" in state:  # checkpoints written before it was recorded leave the log as it is
        trim_monitor_logs(model.get_env(), state["monitor_logs"])
    if eval_env is not None and state["eval_env"] is not None:
        set_vec_env_state(eval_env, state["eval_env"])
    model.action_space = state["action_space"]
    set_torch_generators(state)
    np.random.set_state(state["numpy"])
    random.setstate(state["random"])
    generators = {name: state.get(name) for name in ("torch", "cuda")}  # not the envs' states, kept for the whole run
    return RestoreGsdeNoise(state.get("gsde_noise", []), generators)
