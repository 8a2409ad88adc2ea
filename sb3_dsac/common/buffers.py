"""DSAC's default replay buffer: SB3's, leaner for float64 observations."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

__all__ = ["DSACReplayBuffer"]


class DSACReplayBuffer(ReplayBuffer):
    """
    SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` with two changes for speed and memory:

    - float64 ``Box`` observations (MuJoCo's) are stored as float32, the precision the networks
      read them at: half the memory (about 3 GB less for Humanoid's 1e6 transitions) and no cast
      of each sampled batch. The values are the same: the cast happens when a transition is added
      instead of when it is sampled.
    - a sampled batch becomes tensors without a second copy: the arrays ``_get_samples`` builds
      are already fresh copies (fancy indexing), so :meth:`to_torch` wraps them.

    Everything else (timeouts, ``optimize_memory_usage``, several envs, saving with
    ``save_replay_buffer``) is SB3's. DSAC uses it for ``Box`` observations when no
    ``replay_buffer_class`` is given, with ``float32_observations=False`` under ``VecNormalize``
    (which normalises the stored raw observations in float64).

    :param float32_observations: Store float64 ``Box`` observations as float32
    :param kwargs: :class:`~stable_baselines3.common.buffers.ReplayBuffer`'s arguments
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *args: Any,
        float32_observations: bool = True,
        **kwargs: Any,
    ) -> None:
        if float32_observations and isinstance(observation_space, spaces.Box) and observation_space.dtype == np.float64:
            observation_space = spaces.Box(
                observation_space.low.astype(np.float32), observation_space.high.astype(np.float32), dtype=np.float32
            )
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)

    def to_torch(self, array: np.ndarray, copy: bool = True) -> th.Tensor:
        """The array as a tensor on the buffer's device, sharing its memory on the CPU (see the class)."""
        return th.as_tensor(array, device=self.device)
