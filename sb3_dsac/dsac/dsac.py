"""Distributional Soft Actor-Critic (DSAC-T) for Stable-Baselines3."""

import math
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples
from stable_baselines3.common.utils import get_parameters_by_name

from sb3_dsac.callbacks import BASE_PARAMS, CONTROLLERS, AlphaController, make_alpha_controller
from sb3_dsac.common.checks import is_finite_number, is_non_negative_int, is_positive_int, is_positive_number
from sb3_dsac.common.distributional import (
    CLIP_BOUND_STDS,
    clip_target_sample,
    gaussian_critic_loss,
    gaussian_td_targets,
    update_running_std,
)
from sb3_dsac.common.quantile import quantile_huber_loss, quantile_td_targets
from sb3_dsac.common.risk import RiskMeasure
from sb3_dsac.dsac.policies import CnnPolicy, DSACActor, DSACPolicy, MlpPolicy, MultiInputPolicy, check_critic_type

SelfDSAC = TypeVar("SelfDSAC", bound="DSAC")


class UpdateStatistics:
    """
    Bounded history of per-gradient-step training statistics, for callbacks.

    :param maxlen: How many gradient steps are kept
    """

    def __init__(self, maxlen: int = 10_000) -> None:
        #: Batch mean of the predicted return variance (sigma^2, or the variance across the quantiles;
        #: mean over the critics), one per update
        self.return_variance: deque[float] = deque(maxlen=maxlen)
        #: Critic loss, one per update
        self.critic_loss: deque[float] = deque(maxlen=maxlen)


class DSAC(OffPolicyAlgorithm):
    """
    Distributional Soft Actor-Critic, with a Gaussian (DSAC-T) or a quantile (DSAC of Ma et al.) critic.

    ``critic_type="gaussian"``: DSAC-T, Duan et al. 2023, https://arxiv.org/abs/2310.05858 ; twin
    Gaussian critics, expected-value substitution for the mean target, a clipped sampled target
    for the variance, variance-based loss weighting, and delayed actor updates.
    ``critic_type="quantile"``: Ma et al. 2020, https://arxiv.org/abs/2004.14547 ; twin quantile
    critics trained with the quantile Huber loss against per-quantile twin-minimum targets (or
    TQC's truncation), and risk-sensitive actor objectives. Both names are "DSAC". The variance-adaptive
    entropy controllers of "Distributional Soft Actor-Critic with Adaptive Entropy Regularization"
    drive ``alpha`` through :meth:`set_ent_coef` and read :attr:`update_stats`.

    Defaults and their source (DSAC-v2 / GOPS MuJoCo training scripts unless noted):
    ``learning_rate=1e-4`` (value and policy), ``ent_coef_learning_rate=3e-4``, ``tau=0.005``,
    ``gamma=0.99``, ``batch_size=256``, ``buffer_size=1e6``, ``policy_delay=2``, ``tau_b=0.005``,
    networks 3 x 256 GELU (:class:`~sb3_dsac.dsac.policies.DSACPolicy`), target entropy ``-dim(A)``.
    SB3 conventions instead of the reference: ``ent_coef="auto"`` starts at 1.0 (the reference's
    ``log_alpha = 1`` starts at e), ``learning_starts=100`` (reference: 1e4), ``reward_scale=1``
    (the DSAC-v2 MuJoCo scripts use 1, GOPS 0.2), and the target action comes from the current
    policy, as in SB3 SAC (the reference keeps a Polyak-averaged target policy).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Adam learning rate of actor and critics, or a schedule of the remaining progress
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many steps to collect before learning starts
    :param batch_size: Minibatch size of each gradient step
    :param tau: Soft update coefficient of the target critics
    :param gamma: Discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or ``(n, "episode")``
    :param gradient_steps: Gradient steps after each rollout (-1: as many as env steps collected)
    :param action_noise: Optional action noise for exploration
    :param replay_buffer_class: Replay buffer class (for instance ``HerReplayBuffer``)
    :param replay_buffer_kwargs: Keyword arguments of the replay buffer
    :param optimize_memory_usage: Memory efficient replay buffer variant
    :param n_steps: n-step returns (``NStepReplayBuffer``); its per-transition discounts are honoured
    :param ent_coef: Entropy coefficient alpha: a float (fixed), ``"auto"`` (learned, starting at 1)
        or ``"auto_<x>"`` (learned, starting at x)
    :param ent_coef_learning_rate: Adam learning rate of the learned entropy coefficient
    :param target_entropy: Target entropy of the learned coefficient, ``"auto"`` = ``-dim(A)``
    :param policy_delay: The critics step every gradient step; the actor, alpha and the target
        critics every ``policy_delay`` gradient steps
    :param reward_scale: Rewards are multiplied by this inside the update (the buffer keeps raw rewards)
    :param critic_type: ``"gaussian"`` (DSAC-T) or ``"quantile"`` (Ma et al. 2020)
    :param n_quantiles: Quantiles per critic (quantile critic)
    :param top_quantiles_to_drop: Quantile critic only: None takes the per-quantile twin minimum in
        the target; an integer k pools the critics' quantiles and drops the top k per critic (TQC)
    :param risk: Actor objective: ``"neutral"``, ``"cvar_<eta>"``, ``"wang_<eta>"`` or ``"mean_std_<lambda>"``
        (see :mod:`sb3_dsac.common.risk`); every measure has a closed form for the Gaussian critic
    :param clip_bound: Clipping boundary b of the sampled target: ``"adaptive"`` (``b_i = 3 sigma_bar_i``,
        DSAC-T) or a positive float (fixed, the older DSAC's ``b = 10``)
    :param tau_b: Smoothing coefficient of the running mean ``sigma_bar`` of each critic's std
    :param alpha_controller: Optional ``dict(kind=..., **kwargs)`` of a :mod:`sb3_dsac.callbacks`
        controller (kinds: ``linear_decay``, ``exponential_decay``, ``linear_adaptive``,
        ``exponential_adaptive``, ``multiplicative``) that :meth:`learn` attaches to every run, for
        example ``dict(kind="exponential_adaptive", beta=0.5, v_low=0.05, v_high=0.5)``. As a
        constructor argument it is saved with the model and reachable by rl-zoo3's Optuna sampler;
        it replaces (with a warning) any controller callback given to :meth:`learn`.
    :param update_stats_window: How many gradient steps :attr:`update_stats` keeps
    :param check_inputs: Refuse (``ValueError``) observations and rewards with NaN or inf from the
        environment. Non-finite losses always stop training with a ``FloatingPointError`` that
        names the quantity and the gradient step.
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new gSDE noise matrix every n steps (-1: once per rollout)
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling during warm up
    :param stats_window_size: Episodes averaged in the rollout logs
    :param tensorboard_log: Tensorboard log folder (None: no tensorboard)
    :param policy_kwargs: Extra arguments of the policy (see :class:`~sb3_dsac.dsac.policies.DSACPolicy`)
    :param verbose: 0 no output, 1 info, 2 debug
    :param seed: Seed of the pseudo random generators
    :param device: Device (cpu, cuda, ...), ``"auto"`` uses a GPU when there is one
    :param _init_setup_model: Whether to build the networks at creation
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DSACPolicy
    actor: DSACActor

    def __init__(
        self,
        policy: str | type[DSACPolicy],
        env: GymEnv | str,
        learning_rate: float | Callable[[float], float] = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        ent_coef_learning_rate: float = 3e-4,
        target_entropy: str | float = "auto",
        policy_delay: int = 2,
        reward_scale: float = 1.0,
        critic_type: str = "gaussian",
        n_quantiles: int = 25,
        top_quantiles_to_drop: int | None = None,
        risk: str = "neutral",
        clip_bound: str | float = "adaptive",
        tau_b: float = 0.005,
        alpha_controller: dict[str, Any] | None = None,
        update_stats_window: int = 10_000,
        check_inputs: bool = True,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_critic_type(critic_type)
        if isinstance(policy, type) and not issubclass(policy, DSACPolicy):
            raise TypeError(
                f"policy must be 'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy' or a DSACPolicy subclass, got {policy.__name__}"
                " (loading a file saved by another algorithm? load it with that algorithm's class)"
            )
        policy_kwargs = dict(policy_kwargs or {})
        for name, value in (("critic_type", critic_type), ("n_quantiles", n_quantiles)):
            if policy_kwargs.setdefault(name, value) != value:
                raise ValueError(f"{name}={value!r} and policy_kwargs[{name!r}]={policy_kwargs[name]!r} disagree: pass {name} to DSAC only")
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            support_multi_env=True,
        )
        action_space = getattr(self, "action_space", None)  # absent while loading
        if action_space is not None and not isinstance(action_space, spaces.Box):
            raise TypeError(f"DSAC needs a continuous action space: env.action_space must be a gymnasium.spaces.Box, got {action_space}")
        self.ent_coef = ent_coef
        self.ent_coef_learning_rate = ent_coef_learning_rate
        self.target_entropy = target_entropy
        self.policy_delay = policy_delay
        self.reward_scale = reward_scale
        self.critic_type = critic_type
        self.n_quantiles = n_quantiles
        self.top_quantiles_to_drop = top_quantiles_to_drop
        self.risk = risk
        self.clip_bound = clip_bound
        self.tau_b = tau_b
        self.alpha_controller = alpha_controller
        self.update_stats_window = update_stats_window
        self.check_inputs = check_inputs
        # True once set_ent_coef() took alpha over from the dual update; saved with the model
        self.ent_coef_frozen = False
        self.update_stats = UpdateStatistics(update_stats_window)
        self.log_ent_coef: th.Tensor
        self.ent_coef_optimizer: th.optim.Adam | None = None
        self.return_std_bar: th.Tensor

        if _init_setup_model:
            self._setup_model()  # checks the arguments first
        else:
            self._check_arguments()

    def _check_arguments(self) -> None:
        """Raise a ``ValueError`` naming the first invalid argument and what is allowed."""
        if not is_finite_number(self.tau) or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if not is_finite_number(self.gamma) or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not is_positive_int(self.batch_size):
            raise ValueError(f"batch_size must be an integer >= 1, got {self.batch_size!r}")
        if not is_positive_int(self.buffer_size):
            raise ValueError(f"buffer_size must be an integer >= 1, got {self.buffer_size!r}")
        if not is_non_negative_int(self.learning_starts):
            raise ValueError(f"learning_starts must be an integer >= 0, got {self.learning_starts!r}")
        if not (is_positive_int(self.gradient_steps) or self.gradient_steps == -1):
            raise ValueError(f"gradient_steps must be an integer >= 1, or -1 (as many as env steps collected), got {self.gradient_steps!r}")
        # 0 is allowed: rl-zoo3's enjoy loads models with learning_rate=0
        if not callable(self.learning_rate) and not (is_finite_number(self.learning_rate) and self.learning_rate >= 0):
            raise ValueError(f"learning_rate must be a float >= 0 or a schedule, got {self.learning_rate!r}")
        if _initial_ent_coef(self.ent_coef) is None:
            raise ValueError(f"ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>', got {self.ent_coef!r}")
        if not is_positive_number(self.ent_coef_learning_rate):
            raise ValueError(f"ent_coef_learning_rate must be > 0, got {self.ent_coef_learning_rate!r}")
        if self.target_entropy != "auto" and not is_finite_number(self.target_entropy):
            raise ValueError(f"target_entropy must be 'auto' or a float, got {self.target_entropy!r}")
        if not is_positive_int(self.policy_delay):
            raise ValueError(f"policy_delay must be an integer >= 1, got {self.policy_delay!r}")
        if not is_positive_number(self.reward_scale):
            raise ValueError(f"reward_scale must be a finite float > 0, got {self.reward_scale!r}")
        if self.clip_bound != "adaptive" and not is_positive_number(self.clip_bound):
            raise ValueError(f"clip_bound must be 'adaptive' or a float > 0, got {self.clip_bound!r}")
        if not is_finite_number(self.tau_b) or not 0.0 < self.tau_b <= 1.0:
            raise ValueError(f"tau_b must be in (0, 1], got {self.tau_b!r}")
        if self.top_quantiles_to_drop is not None:
            if self.critic_type != "quantile":
                raise ValueError("top_quantiles_to_drop needs critic_type='quantile'; the Gaussian critic takes the twin minimum")
            if isinstance(self.top_quantiles_to_drop, bool) or not isinstance(self.top_quantiles_to_drop, int | np.integer):
                raise ValueError(f"top_quantiles_to_drop must be None or an integer in [0, n_quantiles), got {self.top_quantiles_to_drop!r}")
            if not 0 <= self.top_quantiles_to_drop < self.n_quantiles:
                raise ValueError(
                    f"top_quantiles_to_drop must be None or an integer in [0, n_quantiles={self.n_quantiles}), "
                    f"got {self.top_quantiles_to_drop!r}"
                )
        self.risk_measure = RiskMeasure.parse(self.risk)
        if self.alpha_controller is not None:
            make_alpha_controller(self.alpha_controller)  # raises naming what is wrong
        if not is_positive_int(self.update_stats_window):
            raise ValueError(f"update_stats_window must be an integer >= 1, got {self.update_stats_window!r}")

    def _setup_model(self) -> None:
        # Again here: DSAC.load(path, **kwargs) and rl-zoo3's --trained-agent set arguments after __init__
        self._check_arguments()
        if self.update_stats.critic_loss.maxlen != self.update_stats_window:
            old, self.update_stats = self.update_stats, UpdateStatistics(self.update_stats_window)
            self.update_stats.critic_loss.extend(old.critic_loss)
            self.update_stats.return_variance.extend(old.return_variance)
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        space = self.observation_space
        self._cast_observations = isinstance(space, spaces.Box) and not is_image_space(space) and space.dtype == np.float64
        # Cached parameter lists for the hot path (not saved: rebuilt here after loading)
        self._actor_parameters = list(self.actor.parameters())
        self._critic_parameters = list(self.critic.parameters())
        self._critic_target_parameters = list(self.critic_target.parameters())

        if self.target_entropy == "auto":
            self.target_entropy = -float(np.prod(self.action_space.shape))  # type: ignore[union-attr]
        self.target_entropy = float(self.target_entropy)
        self._setup_ent_coef()
        # Negative: not initialised yet, the first batch sets it (DSAC-T)
        self.return_std_bar = th.full((self.critic.n_critics,), -1.0, device=self.device)

    def _setup_ent_coef(self) -> None:
        """The entropy coefficient is always ``exp(log_ent_coef)``; it has an optimiser when learned."""
        init_value = _initial_ent_coef(self.ent_coef)
        assert init_value is not None
        self.log_ent_coef = th.full((1,), math.log(init_value), device=self.device)
        if isinstance(self.ent_coef, str):
            self.log_ent_coef.requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.ent_coef_learning_rate)
        else:
            self.ent_coef_optimizer = None

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    # --- The alpha API for controllers -------------------------------------------------------

    @property
    def ent_coef_value(self) -> float:
        """The entropy coefficient alpha that the next update uses."""
        return float(self.log_ent_coef.detach().exp().item())

    @property
    def learns_ent_coef(self) -> bool:
        """Whether the dual (target-entropy) update is driving alpha."""
        return self.ent_coef_optimizer is not None and not self.ent_coef_frozen

    def set_ent_coef(self, value: float) -> None:
        """
        Set alpha from outside (for example from a controller callback) and switch the dual
        temperature update off. The tensor is filled in place, so its optimiser and saving stay valid.

        :param value: The new entropy coefficient, a finite float > 0
        """
        if not is_positive_number(value):
            raise ValueError(f"ent_coef value must be a finite float > 0, got {value!r}")
        with th.no_grad():
            self.log_ent_coef.fill_(math.log(float(value)))
        self.ent_coef_frozen = True

    def unfreeze_ent_coef(self) -> None:
        """Let the dual (target-entropy) update drive alpha again, from its current value (``ent_coef="auto"`` only)."""
        if self.ent_coef_optimizer is None:
            raise ValueError(f"ent_coef={self.ent_coef!r} is fixed: only a model built with ent_coef='auto' learns alpha")
        self.ent_coef_frozen = False

    # --- The update ----------------------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])

        critic_stats: list[th.Tensor] = []
        actor_stats: list[th.Tensor] = []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self._as_float32(self.replay_buffer.sample(batch_size, env=self._vec_normalize_env))  # type: ignore[union-attr]
            if self.use_sde:
                self.actor.reset_noise()
            ent_coef = self.log_ent_coef.detach().exp()
            critic_stats.append(self._critic_step(replay_data, ent_coef))
            if self._n_updates % self.policy_delay == 0:
                actor_stats.append(self._actor_step(replay_data.observations, ent_coef))
                self._update_target()

        self._record_stats(th.stack(critic_stats).cpu().numpy(), th.stack(actor_stats).cpu().numpy() if actor_stats else None)

    def _as_float32(self, replay_data: ReplayBufferSamples) -> ReplayBufferSamples:
        """
        Float64 Box observations (MuJoCo's) cast once per batch instead of in each of the five
        feature extractions of an update; preprocessing would cast them the same way.
        """
        if not self._cast_observations:
            return replay_data
        return replay_data._replace(
            observations=replay_data.observations.float(), next_observations=replay_data.next_observations.float()
        )

    def _critic_step(self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor) -> th.Tensor:
        """
        One gradient step of the critics; everything but the loss is shared by both critic types.

        :return: ``[critic_loss, return_variance, return_std, q_mean, ent_coef]`` as a tensor (no host sync)
        """
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        rewards = self.reward_scale * replay_data.rewards
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
            next_dist = self.critic_target(replay_data.next_observations, next_actions)
        dist = self.critic(replay_data.observations, replay_data.actions)
        loss_fn = self._quantile_loss if self.critic_type == "quantile" else self._gaussian_loss
        critic_loss = loss_fn(dist, next_dist, next_log_prob.reshape(-1, 1), rewards, replay_data.dones, discounts, ent_coef)

        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()

        with th.no_grad():
            mean, std = self._moments(dist)
            return th.stack([critic_loss.detach(), std.square().mean(), std.mean(), mean.mean(), ent_coef[0]])

    def _gaussian_loss(
        self,
        dist: tuple[th.Tensor, th.Tensor],
        next_dist: tuple[th.Tensor, th.Tensor],
        next_log_prob: th.Tensor,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """DSAC-T's critic loss (SPEC section 2); updates the running std ``sigma_bar`` first."""
        mean, std = dist
        with th.no_grad():
            target_mean, target_sample = gaussian_td_targets(*next_dist, next_log_prob, rewards, dones, discounts, ent_coef)
            self.return_std_bar.copy_(update_running_std(self.return_std_bar, std, self.tau_b))
            bound = CLIP_BOUND_STDS * self.return_std_bar if self.clip_bound == "adaptive" else float(self.clip_bound)
            target_clipped = clip_target_sample(target_sample, mean.detach(), bound)
        return gaussian_critic_loss(mean, std, target_mean, target_clipped, self.return_std_bar)

    def _quantile_loss(
        self,
        quantiles: th.Tensor,
        next_quantiles: th.Tensor,
        next_log_prob: th.Tensor,
        rewards: th.Tensor,
        dones: th.Tensor,
        discounts: th.Tensor | float,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """Quantile Huber loss of every critic against the shared target quantiles (SPEC section 3)."""
        with th.no_grad():
            targets = quantile_td_targets(
                next_quantiles, next_log_prob, rewards, dones, discounts, ent_coef, self.top_quantiles_to_drop
            )
        return quantile_huber_loss(quantiles, targets)

    def _moments(self, dist: Any) -> tuple[th.Tensor, th.Tensor]:
        """Mean and standard deviation of each predicted return distribution, each ``(batch, n_critics)``."""
        if self.critic_type == "quantile":
            return dist.mean(dim=-1), dist.std(dim=-1, unbiased=False)
        return dist

    def _policy_value(self, dist: Any) -> th.Tensor:
        """The value the actor maximises: the risk measure of each critic, then the twin minimum
        (the mean over critics with TQC's truncation, as TQC does), ``(batch, 1)``."""
        if self.critic_type == "quantile":
            values = self.risk_measure.quantile_value(dist)
        else:
            values = self.risk_measure.gaussian_value(*dist)
        if self.top_quantiles_to_drop is not None:
            return values.mean(dim=1, keepdim=True)
        return values.min(dim=1, keepdim=True).values

    def _actor_step(self, observations: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        """
        One gradient step of the actor ``mean(alpha log pi - value)`` and, when learned, of alpha.

        :return: ``[actor_loss, ent_coef_loss]`` (0 when alpha is not learned)
        """
        actions_pi, log_prob = self.actor.action_log_prob(observations)
        log_prob = log_prob.reshape(-1, 1)
        actor_loss = (ent_coef * log_prob - self._policy_value(self.critic(observations, actions_pi))).mean()
        self.actor.optimizer.zero_grad()
        # Only the actor's gradients: the critic weights get none from this loss
        actor_loss.backward(inputs=self._actor_parameters)
        self.actor.optimizer.step()

        if self.learns_ent_coef:
            assert self.ent_coef_optimizer is not None
            ent_coef_loss = -(self.log_ent_coef * (log_prob.detach() + self.target_entropy)).mean()
            self.ent_coef_optimizer.zero_grad()
            ent_coef_loss.backward()
            self.ent_coef_optimizer.step()
        else:
            ent_coef_loss = th.zeros((), device=self.device)
        return th.stack([actor_loss.detach(), ent_coef_loss.detach()])

    def _update_target(self) -> None:
        """Polyak update of the target critics: ``target <- (1 - tau) target + tau online``."""
        with th.no_grad():
            th._foreach_lerp_(self._critic_target_parameters, self._critic_parameters, self.tau)
            if self.batch_norm_stats:
                th._foreach_copy_(self.batch_norm_stats_target, self.batch_norm_stats)

    def _record_stats(self, critic_stats: np.ndarray, actor_stats: np.ndarray | None) -> None:
        """Check, log the means over this ``train()`` call and extend :attr:`update_stats` (one host sync)."""
        self._check_finite(critic_stats, CRITIC_STATS, first_update=self._n_updates - len(critic_stats) + 1, every=1)
        if actor_stats is not None:
            first_actor_update = self._n_updates - len(critic_stats) + 1
            first_actor_update += (-first_actor_update) % self.policy_delay
            self._check_finite(actor_stats, ACTOR_STATS, first_update=first_actor_update, every=self.policy_delay)
        critic_loss, return_var, return_std, q_mean, ent_coef = critic_stats.T
        self.update_stats.critic_loss.extend(critic_loss.tolist())
        self.update_stats.return_variance.extend(return_var.tolist())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", float(np.mean(ent_coef)))
        self.logger.record("train/critic_loss", float(np.mean(critic_loss)))
        self.logger.record("train/return_std", float(np.mean(return_std)))
        self.logger.record("train/q_mean", float(np.mean(q_mean)))
        if actor_stats is not None:
            self.logger.record("train/actor_loss", float(np.mean(actor_stats[:, 0])))
            if self.learns_ent_coef:
                self.logger.record("train/ent_coef_loss", float(np.mean(actor_stats[:, 1])))

    def _check_finite(self, stats: np.ndarray, names: tuple[str, ...], first_update: int, every: int) -> None:
        """Stop training with an error naming the first non-finite quantity and its gradient step."""
        bad = np.argwhere(~np.isfinite(stats))
        if len(bad) == 0:
            return
        row, column = bad[0]
        raise NonFiniteError(
            f"DSAC: {names[column]} became {stats[row, column]} at gradient step {first_update + row * every} "
            f"(env step {self.num_timesteps}); lower the learning rate or reward_scale, or check the environment"
        )

    def _store_transition(self, replay_buffer: ReplayBuffer, buffer_action: np.ndarray, new_obs: Any, reward: np.ndarray,
                          dones: np.ndarray, infos: list[dict[str, Any]]) -> None:  # fmt: skip
        if self.check_inputs:
            _check_finite_input("reward", reward, self.num_timesteps)
            _check_finite_input("observation", new_obs, self.num_timesteps)
            _check_finite_input("observation", self._last_obs, self.num_timesteps)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def learn(
        self: SelfDSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDSAC:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=self._with_alpha_controller(callback),
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _with_alpha_controller(self, callback: MaybeCallback) -> MaybeCallback:
        """
        Attach the ``alpha_controller`` of this model. It is the run's controller: an
        :class:`~sb3_dsac.callbacks.AlphaController` passed as a callback (for example a YAML
        ``callback:`` of rl-zoo3, rebuilt with fixed arguments for every Optuna trial) is replaced
        by it, with a warning. The replaced controller's settings that ``alpha_controller`` does
        not give (signal, window, epoch, initial alpha, clamps; and its rule's own arguments when
        the kind is the same) carry over, so a sampled ``beta`` and band tune the YAML's controller.
        """
        if self.alpha_controller is None:
            return callback
        callbacks = [] if callback is None else list(callback) if isinstance(callback, list) else [callback]
        replaced: list[AlphaController] = []
        kept = [cb for cb in (_without_controllers(cb, replaced) for cb in callbacks) if cb is not None]
        spec = dict(self.alpha_controller)
        if replaced:
            warnings.warn(
                f"alpha_controller={self.alpha_controller!r} replaces the {type(replaced[0]).__name__} callback passed to learn()",
                stacklevel=3,
            )
            same_kind = CONTROLLERS[spec["kind"]] is type(replaced[0])
            inherited = {k: v for k, v in replaced[0].config.items() if k in BASE_PARAMS or same_kind}
            spec = {**inherited, **spec}
        return [*kept, make_alpha_controller(spec)]

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "actor",
            "critic",
            "critic_target",
            "_cast_observations",
            "_actor_parameters",
            "_critic_parameters",
            "_critic_target_parameters",
            "batch_norm_stats",
            "batch_norm_stats_target",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        if self.ent_coef_optimizer is not None:
            state_dicts.append("ent_coef_optimizer")
        return state_dicts, ["log_ent_coef", "return_std_bar"]


class NonFiniteError(FloatingPointError, ValueError):
    """A loss or training statistic became NaN or inf. Also a ``ValueError``, so that rl-zoo3's
    Optuna objective prunes a diverging trial instead of stopping the study."""


#: The per-update quantities of ``_critic_step`` and ``_actor_step``, in their order.
CRITIC_STATS = ("critic_loss", "return_variance", "return_std", "q_mean", "ent_coef")
ACTOR_STATS = ("actor_loss", "ent_coef_loss")


def _check_finite_input(name: str, value: Any, step: int) -> None:
    """Raise ``ValueError`` if an environment output holds NaN or inf (integer arrays cannot)."""
    arrays = value.items() if isinstance(value, dict) else [("", value)]
    for key, array in arrays:
        array = np.asarray(array)
        if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
            where = f" (key {key!r})" if key else ""
            raise ValueError(
                f"DSAC: the environment returned a non-finite {name}{where} at env step {step}: {array.ravel()[:8]}; "
                "fix or wrap the environment (e.g. VecCheckNan), or pass check_inputs=False to store it anyway"
            )


def _without_controllers(callback: Any, removed: list[AlphaController]) -> Any:
    """``callback`` without its AlphaController parts (None if nothing is left); those go to ``removed``."""
    if isinstance(callback, AlphaController):
        removed.append(callback)
        return None
    if isinstance(callback, CallbackList):
        kept = [cb for cb in (_without_controllers(cb, removed) for cb in callback.callbacks) if cb is not None]
        if len(kept) == len(callback.callbacks) and all(a is b for a, b in zip(kept, callback.callbacks, strict=True)):
            return callback
        return CallbackList(kept) if kept else None
    return callback


def _initial_ent_coef(ent_coef: Any) -> float | None:
    """The initial alpha of an ``ent_coef`` argument (a float, "auto" or "auto_<x>"), None if invalid."""
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return 1.0
        prefix, _, init = ent_coef.partition("_")
        try:
            value = float(init)
        except ValueError:
            return None
        return value if prefix == "auto" and math.isfinite(value) and value > 0 else None
    return float(ent_coef) if is_positive_number(ent_coef) else None
