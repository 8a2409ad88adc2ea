"""
Overestimation meter: how far the critic's value is from the soft return the policy realises.

At evaluation time the callback rolls out the current (stochastic) policy and, at every visited
``(s_t, a_t)``, compares the critic's estimate ``Q(s_t, a_t)`` with the realised discounted soft
return from there, with the entropy term as in the critic's target (from the next step on)::

    G_t = sum_{k >= 0} gamma^k r_s(t+k) - alpha sum_{k >= 1} gamma^k log pi(a_{t+k} | s_{t+k})
          [+ gamma^{T-t} (Q(s_T, a_T) - alpha log pi(a_T | s_T)) if the episode was truncated at T]

(with n-step returns, the entropy term at every n-th step only, as that target has it: ``soft_returns``).

``r_s`` is the reward times the model's ``reward_scale`` and ``log pi`` is in its ``entropy_units``
(the critic's units). A truncated episode (time limit) is bootstrapped with the critic at its last
state, as the target does; a terminated one is not. ``q_bias = Q - G``: positive means
overestimation.

The bootstrap carries the critic's own error into ``G``: a critic off by ``b`` everywhere reads
``b (1 - gamma^{T-t})`` at step ``t``, so over an episode truncated at ``T`` the meter reports
``1 - gamma (1 - gamma^T) / ((1 - gamma) T)`` of ``b``: 0.57 at gamma 0.99 and ``T`` 200 (Pendulum),
0.90 at 0.99 and 1000, 0.37 at 0.999 and 1000. Compare runs at the same gamma and episode length.

The estimate ``Q`` is the risk-neutral value of each algorithm's critic, the one set against ``G``:
DSAC the twin minimum of the means (the mean over the critics with ``top_quantiles_to_drop``, as its
actor), SB3 SAC the twin minimum, sb3-contrib TQC the mean of all quantiles.
"""

import os

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac.callbacks.target import alpha_target
from sb3_dsac.common.checks import is_positive_int


def soft_returns(
    rewards: np.ndarray,
    next_log_probs: np.ndarray,
    gamma: float,
    alpha: float,
    bootstrap: float = 0.0,
    n_steps: int = 1,
) -> np.ndarray:
    """
    ``G_t`` for every step of one episode: the fixed point of the critic's target.

    With n-step returns (SB3's ``NStepReplayBuffer``) the target takes the entropy term only where it
    bootstraps, so ``G_t`` carries it at steps ``t + n, t + 2n, ...`` (and in ``bootstrap``)::

        G_t = sum_{k >= 0} gamma^k r_s(t+k) - alpha sum_{j >= 1} gamma^{jn} log pi(a_{t+jn} | s_{t+jn})

    :param rewards: Scaled rewards ``r_s(0..T-1)``
    :param next_log_probs: ``log pi(a_t | s_t)`` for ``t = 0..T-1`` (the first one is not used)
    :param gamma: Discount factor
    :param alpha: Entropy coefficient
    :param bootstrap: Soft value at the state after the last step (0 for a termination)
    :param n_steps: The critic's n of n-step returns
    :return: ``G_0 .. G_{T-1}``
    """
    length = len(rewards)
    discounted = np.zeros(length + 1)  # rewards from step t on, and the bootstrap
    entropy = np.zeros(length)  # sum_j gamma^{jn} log pi at t + jn, seen from step t
    discounted[length] = bootstrap
    for t in range(length - 1, -1, -1):
        discounted[t] = rewards[t] + gamma * discounted[t + 1]
        if t + n_steps < length:
            entropy[t] = gamma**n_steps * (next_log_probs[t + n_steps] + entropy[t + n_steps])
    return discounted[:length] - alpha * entropy


def q_estimate(model: BaseAlgorithm, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """The value the algorithm's actor maximises at ``(obs, actions)``, ``(batch,)``."""
    with th.no_grad():
        output = model.critic(obs, actions)  # type: ignore[attr-defined]
        returns = getattr(model, "returns", None)
        if returns is not None:  # DSAC: its critic type knows (risk-neutral twin minimum)
            return returns.q_estimate(output)
        if isinstance(output, tuple):  # SAC: twin Q-values
            return th.cat(output, dim=1).min(dim=1).values
        return output.mean(dim=(1, 2))  # TQC: (batch, critics, quantiles)


class QBiasCallback(BaseCallback):
    """
    Logs ``eval/q_bias`` (mean of ``Q - G`` over the visited pairs) and ``eval/q_bias_std`` every
    ``eval_freq`` env steps; works with DSAC, SB3 SAC and sb3-contrib TQC.

    :param eval_env: A single (not vectorised) environment of the same task, giving the
        observations the model trains on (the same wrappers and normalisation)
    :param eval_freq: Evaluate every this many env steps (of all envs together: at 10 000, 20 000, ...,
        with any number of envs, and on the run's own step count when it resumes)
    :param n_episodes: Episodes per evaluation
    :param log_path: Folder for ``q_bias.npz`` (timesteps, mean, std), or None
    :param verbose: 1 prints each evaluation
    """

    def __init__(
        self, eval_env: gym.Env, eval_freq: int = 10_000, n_episodes: int = 5, log_path: str | None = None, verbose: int = 0
    ):
        super().__init__(verbose)
        if not isinstance(eval_env, gym.Env):  # a VecEnv is not one
            raise TypeError(f"eval_env must be a single gymnasium.Env (not vectorised), got {type(eval_env).__name__}")
        if not is_positive_int(eval_freq):
            raise ValueError(f"eval_freq must be an integer >= 1 (env steps), got {eval_freq!r}")
        if not is_positive_int(n_episodes):
            raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.log_path = log_path
        self.history: list[tuple[int, float, float]] = []

    def _init_callback(self) -> None:
        if self.model.get_vec_normalize_env() is not None:
            raise ValueError(
                "QBiasCallback: the model trains on a VecNormalize env, whose normalised rewards and observations "
                "the single eval_env does not give; the meter supports models trained without VecNormalize"
            )

    def _on_step(self) -> bool:
        # Each call is one step of every env: evaluate when it crosses a multiple of eval_freq env steps
        if self.num_timesteps // self.eval_freq > (self.num_timesteps - self.model.n_envs) // self.eval_freq:
            self.evaluate()
        return True

    def evaluate(self) -> np.ndarray:
        """
        Run the episodes, log, and return every ``Q - G`` of this evaluation.

        The policy's actions are drawn from a fork of torch's random generators, so training goes on
        with the draws it would have had without the meter.
        """
        cuda = [self.model.device] if self.model.device.type == "cuda" else []
        with th.random.fork_rng(devices=cuda):
            biases = np.concatenate([self._episode_bias() for _ in range(self.n_episodes)])
        mean, std = float(biases.mean()), float(biases.std())
        self.history.append((self.num_timesteps, mean, std))
        self.logger.record("eval/q_bias", mean)
        self.logger.record("eval/q_bias_std", std)
        if self.log_path is not None:
            os.makedirs(self.log_path, exist_ok=True)
            np.savez(os.path.join(self.log_path, "q_bias.npz"), *map(np.array, zip(*self.history, strict=True)))
        if self.verbose >= 1:
            print(f"q_bias at {self.num_timesteps} steps: {mean:.3f} +/- {std:.3f}")
        return biases

    def _policy_step(self, obs: np.ndarray) -> tuple[np.ndarray, float, th.Tensor]:
        """Sample a ~ pi(.|s) in the model's [-1, 1] units; return the env action, log pi and the tensors."""
        obs_tensor = self.model.policy.obs_to_tensor(obs)[0]
        with th.no_grad():
            action, log_prob = self.model.actor.action_log_prob(obs_tensor)  # type: ignore[attr-defined]
        env_action = self.model.policy.unscale_action(action.cpu().numpy())[0]
        return env_action, float(log_prob.item()), (obs_tensor, action)

    def _episode_bias(self) -> np.ndarray:
        target = alpha_target(self.model)
        gamma, alpha, scale, shift = float(self.model.gamma), target.alpha, target.reward_scale, target.log_prob_shift
        obs, _ = self.eval_env.reset()
        rewards, log_probs, estimates = [], [], []
        done = truncated = False
        while not (done or truncated):
            env_action, log_prob, (obs_tensor, action) = self._policy_step(obs)
            estimates.append(float(q_estimate(self.model, obs_tensor, action)[0]))
            log_probs.append(log_prob + shift)
            obs, reward, done, truncated, _ = self.eval_env.step(env_action)
            rewards.append(scale * float(reward))
        bootstrap = 0.0
        if truncated and not done:
            _, log_prob, (obs_tensor, action) = self._policy_step(obs)
            bootstrap = float(q_estimate(self.model, obs_tensor, action)[0]) - alpha * (log_prob + shift)
        n_steps = getattr(self.model.replay_buffer, "n_steps", 1)  # SB3's NStepReplayBuffer's, or one
        returns = soft_returns(np.array(rewards), np.array(log_probs), gamma, alpha, bootstrap, n_steps)
        return np.array(estimates) - returns
