"""Networks of DSAC: SB3's tanh-Gaussian actor and batched distributional twin critics."""

import math
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_dsac.common.checks import is_positive_int
from sb3_dsac.common.critic_types import check_critic_type
from sb3_dsac.common.torch_layers import BatchedMLP

#: DSAC's networks, SB3 SAC's and TQC's: 2 hidden layers of 256 units, ReLU, for actor and critics (measured against
#: DSAC-T's on Humanoid-v4, Hopper-v4 and InvertedDoublePendulum-v4: the DSAC page's "Comments")
DEFAULT_NET_ARCH = (256, 256)
DEFAULT_ACTIVATION_FN: type[nn.Module] = nn.ReLU
#: DSAC-T's networks (DSAC-v2 / GOPS MuJoCo scripts): 3 hidden layers of 256 units, GELU. The defaults until 0.2.0
#: took SAC's: a saved file that leaves them out was built with them (:func:`~sb3_dsac.dsac.dsac.file_defaults`)
DSAC_T_NET_ARCH = (256, 256, 256)
DSAC_T_ACTIVATION_FN: type[nn.Module] = nn.GELU
#: Optimisers that get ``fused=True`` when no ``optimizer_kwargs`` are given.
FUSED_OPTIMIZERS = (th.optim.Adam, th.optim.AdamW)


class DSACActor(Actor):
    """
    SB3 SAC's tanh-Gaussian actor with a leaner :meth:`action_log_prob`.

    The log-probability is SB3's ``log N(u; mu, sigma) - sum log(1 - tanh(u)^2 + 1e-6)`` written
    with the sampling noise directly, without building a ``torch.distributions.Normal`` (whose
    argument validation costs a dozen small ops per call); values and gradients are the same.
    gSDE uses SB3's path unchanged.
    """

    #: The epsilon of SB3's squash correction
    SQUASH_EPS = 1e-6

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """SB3's actions (``tanh(mu)``, or ``tanh(mu + sigma * noise)``, the same draw), without a ``Normal``."""
        if self.use_sde:
            return super().forward(obs, deterministic)
        mean_actions, log_std, _ = self.get_action_dist_params(obs)
        if deterministic:
            return th.tanh(mean_actions)
        return self._sample(mean_actions, log_std)[0]

    @staticmethod
    def _sample(mean_actions: th.Tensor, log_std: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The squashed draw ``tanh(mu + sigma * noise)``, ``noise ~ N(0, 1)``, and the noise."""
        noise = th.randn_like(mean_actions)
        return th.tanh(mean_actions + log_std.exp() * noise), noise

    def action_log_prob(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        if self.use_sde:
            return super().action_log_prob(obs)
        mean_actions, log_std, _ = self.get_action_dist_params(obs)
        actions, noise = self._sample(mean_actions, log_std)
        log_prob = (
            -0.5 * noise.square() - log_std - 0.5 * math.log(2 * math.pi) - th.log(1 - actions.square() + self.SQUASH_EPS)
        )
        return actions, log_prob.sum(dim=1)


class DistributionalCritic(BaseModel):
    """
    The distributional twin critics: all critics live in one
    :class:`~sb3_dsac.common.torch_layers.BatchedMLP` that reads ``(features(s), a)`` and returns
    one tensor ``(batch, n_critics, output_dim)``, whatever the critic type; the type's
    :class:`~sb3_dsac.common.distribution.ReturnDistribution` reads it (for instance
    ``(mu, softplus^-1 sigma)`` for the Gaussian critic, ``N`` quantiles for the quantile critic).

    :param observation_space: Observation space
    :param action_space: Action space
    :param net_arch: Hidden layer sizes of each critic
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param output_dim: Outputs of each critic
    :param activation_fn: Activation function
    :param normalize_images: Whether to divide images by 255
    :param n_critics: Number of critics (2: twin critics)
    :param share_features_extractor: Whether the features extractor is the actor's
        (then it is trained by the actor loss only)
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        output_dim: int,
        activation_fn: type[nn.Module] = DEFAULT_ACTIVATION_FN,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ):
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.n_critics = n_critics
        self.output_dim = output_dim
        self.share_features_extractor = share_features_extractor
        self.q_net = BatchedMLP(n_critics, features_dim + get_action_dim(action_space), output_dim, net_arch, activation_fn)

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """
        :return: ``(batch, n_critics, output_dim)``
        """
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return self.q_net(features, actions)

    def forward_branches(self, obs: PyTorchObs, actions: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        """
        The critics on ``obs`` with each of ``actions``, the observation features and the first
        layer's product with them computed once.

        :return: One ``(batch, n_critics, output_dim)`` per entry of ``actions``
        """
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return self.q_net.forward_branches(features, actions)


class DSACPolicy(SACPolicy):
    """
    Policy class (actor and distributional critics) for DSAC.

    The actor is SB3 SAC's squashed Gaussian :class:`~stable_baselines3.sac.policies.Actor`;
    the critics are built by :meth:`make_critic` according to ``critic_type``. Defaults follow
    SB3 SAC: 2 x 256 hidden units, ReLU, for actor and critics (DSAC-T's: ``net_arch=[256] * 3,
    activation_fn=nn.GELU``).

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule
    :param net_arch: Hidden layers, a list (shared shape) or ``dict(pi=[...], qf=[...])``
    :param activation_fn: Activation function
    :param critic_type: ``"gaussian"`` (DSAC-T) or ``"quantile"`` (Ma et al. 2020)
    :param n_quantiles: Quantiles per critic of the quantile critic
    :param kwargs: Every other :class:`~stable_baselines3.sac.policies.SACPolicy` argument
        (``use_sde``, ``log_std_init``, ``features_extractor_class``, ``optimizer_class``,
        ``optimizer_kwargs``, ``n_critics``, ``share_features_extractor``, ...). Adam and AdamW
        default to ``optimizer_kwargs=dict(fused=True)``.
    """

    actor: DSACActor
    critic: DistributionalCritic
    critic_target: DistributionalCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = DEFAULT_ACTIVATION_FN,
        critic_type: str = "gaussian",
        n_quantiles: int = 25,
        **kwargs: Any,
    ):
        # Set before SACPolicy.__init__, which builds the critics through make_critic()
        check_critic_type(critic_type)
        self.critic_type = critic_type
        if not is_positive_int(n_quantiles) or n_quantiles < 2:
            raise ValueError(f"n_quantiles must be an integer >= 2, got {n_quantiles!r}")
        self.n_quantiles = n_quantiles
        if not is_positive_int(kwargs.get("n_critics", 2)):
            raise ValueError(f"n_critics must be an integer >= 1, got {kwargs['n_critics']!r}")
        if kwargs.get("optimizer_kwargs") is None and kwargs.get("optimizer_class", th.optim.Adam) in FUSED_OPTIMIZERS:
            # One fused kernel per step instead of a loop over parameters
            kwargs["optimizer_kwargs"] = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=list(DEFAULT_NET_ARCH) if net_arch is None else net_arch,
            activation_fn=activation_fn,
            **kwargs,
        )

    def set_training_mode(self, mode: bool) -> None:
        """
        SB3's: the actor and the critics (not the target critics) in training or evaluation mode.

        SB3 switches the mode before every rollout step and every ``train()``, and ``nn.Module.train``
        goes through ``Module.__setattr__`` for each module. So the
        call returns at once when the mode is already set, and sets the flag directly on every
        module that keeps ``nn.Module.train``; a module with its own ``train()`` gets it called.
        """
        if self.training == mode and self.actor.training == mode and self.critic.training == mode:
            return
        for module in (*self.actor.modules(), *self.critic.modules()):
            if type(module).train is nn.Module.train:
                module.__dict__["training"] = mode
            else:
                module.train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            critic_type=self.critic_type,
            n_quantiles=self.n_quantiles,
            normalize_images=self.normalize_images,
            share_features_extractor=self.share_features_extractor,
        )
        return data

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> DSACActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return DSACActor(**actor_kwargs).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> DistributionalCritic:  # type: ignore[override]
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        output_dim = check_critic_type(self.critic_type).output_dim(self.n_quantiles)
        return DistributionalCritic(**critic_kwargs, output_dim=output_dim).to(self.device)


MlpPolicy = DSACPolicy


class CnnPolicy(DSACPolicy):
    """DSAC policy for image observations (NatureCNN features); arguments as :class:`DSACPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(DSACPolicy):
    """DSAC policy for ``Dict`` observations (CombinedExtractor); arguments as :class:`DSACPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
