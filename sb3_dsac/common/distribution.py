"""
What DSAC asks of a critic type: one interface, whatever the critic predicts.

Every critic network returns one tensor shaped ``(batch, n_critics, output_dim)``. A
:class:`ReturnDistribution` says how to read it (:meth:`~ReturnDistribution.moments`), train it
(:meth:`~ReturnDistribution.loss`) and value it for the actor
(:meth:`~ReturnDistribution.risk_value`, :meth:`~ReturnDistribution.policy_value`). The
algorithm never asks which type it has. A new critic type is one module with a subclass and
one line in :data:`sb3_dsac.common.critic_types.CRITIC_TYPES`.
"""

from abc import ABC, abstractmethod
from typing import ClassVar, NamedTuple

import torch as th

from sb3_dsac.common.risk import RiskMeasure

#: The risk-neutral measure: the mean of each critic's distribution
NEUTRAL = RiskMeasure("neutral")


class SoftTDTarget(NamedTuple):
    """
    The parts of the soft Bellman target shared by every critic type:
    ``y = r_s + gamma (1 - d) (next_value - alpha log pi(a'|s'))``. All ``(batch, 1)``.
    """

    #: Rewards times the reward scale
    rewards: th.Tensor
    #: ``(1 - done) * gamma`` (or an n-step buffer's discounts)
    not_done_discount: th.Tensor
    #: ``alpha * log pi(a'|s')``
    entropy_term: th.Tensor

    def of(self, next_value: th.Tensor) -> th.Tensor:
        """The target of a next-state value (any shape that broadcasts against ``(batch, 1)``)."""
        return self.rewards + self.not_done_discount * (next_value - self.entropy_term)


def update_running_std(std_bar: th.Tensor, std: th.Tensor, tau_b: float) -> th.Tensor:
    """
    ``sigma_bar_i <- (1 - tau_b) sigma_bar_i + tau_b mean_batch(sigma_i)``; a negative ``sigma_bar``
    means "not yet initialised" and takes the first batch mean, as DSAC-T does.

    :param std_bar: Running mean per critic, ``(n_critics,)``
    :param std: The online critics' standard deviations, ``(batch, n_critics)``
    :param tau_b: Smoothing coefficient in (0, 1]
    :return: The new running mean, ``(n_critics,)``
    """
    batch_mean = std.detach().mean(dim=0)
    return th.where(std_bar < 0, batch_mean, th.lerp(std_bar, batch_mean, tau_b))


class ReturnDistribution(ABC):
    """
    One critic type: how DSAC reads, trains and values the critics' output.

    Subclasses list the DSAC arguments they take in :attr:`options` (their ``__init__``
    keywords); DSAC passes exactly those, and refuses a non-default value of another type's
    option.
    """

    #: DSAC arguments this type takes (its ``__init__`` keywords)
    options: ClassVar[tuple[str, ...]] = ()

    @staticmethod
    @abstractmethod
    def output_dim(n_quantiles: int) -> int:
        """Outputs of each critic's network."""

    @abstractmethod
    def moments(self, out: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and standard deviation of each predicted return distribution, each ``(batch, n_critics)``."""

    @abstractmethod
    def loss(self, out: th.Tensor, next_out: th.Tensor, target: SoftTDTarget, std_bar: th.Tensor) -> th.Tensor:
        """
        The critic loss of one batch.

        :param out: The online critics at ``(s, a)``, ``(batch, n_critics, output_dim)``
        :param next_out: The target critics at ``(s', a')``, no gradient
        :param target: The shared parts of the soft TD target
        :param std_bar: Running mean of each critic's predicted std, ``(n_critics,)``, already updated with this batch
        :return: Scalar loss
        """

    @abstractmethod
    def risk_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        """The risk measure of each critic's distribution, ``(batch, n_critics)``."""

    def policy_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        """The value the actor maximises: the twin minimum of the risk values, ``(batch, 1)``."""
        return self.risk_value(out, risk).min(dim=1, keepdim=True).values

    def q_estimate(self, out: th.Tensor) -> th.Tensor:
        """
        The risk-neutral value estimate, ``(batch,)``: :meth:`policy_value` of the mean (the twin minimum of
        the means, or what a critic type's actor takes instead, as the truncated quantile critic's mean over
        the critics).
        """
        return self.policy_value(out, NEUTRAL).squeeze(1)
