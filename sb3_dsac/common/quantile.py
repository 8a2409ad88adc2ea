"""
The quantile critic (Ma et al. 2020, DSAC; QR-DQN's quantile regression): its formulas and its
:class:`QuantileReturns` type.

The quantile Huber loss (kappa = 1, midpoints ``tau_hat_j = (2j + 1) / 2N``, asymmetric weights
``|tau_hat_j - 1{u < 0}|``) is the formula of sb3-contrib's ``quantile_huber_loss`` with
``sum_over_quantiles=True`` (summed over the online quantiles, averaged over the rest, as QR-DQN
and Ma et al.). It is not reused as it is: autograd through it keeps a dozen
``(batch, critics, N, N')`` tensors for the backward pass, which made the quantile update 1.6x
slower than the Gaussian one here. :func:`quantile_huber_loss` computes the value and its
closed-form gradient in one pass; the tests check both against sb3-contrib's function.
"""

from typing import ClassVar

import torch as th

from sb3_dsac.common.checks import is_non_negative_int, is_positive_int
from sb3_dsac.common.distribution import ReturnDistribution, SoftTDTarget
from sb3_dsac.common.risk import RiskMeasure

__all__ = ["QuantileReturns", "quantile_huber_loss", "quantile_td_targets"]


class _QuantileHuberLoss(th.autograd.Function):
    """Value and gradient of the quantile Huber loss; ``target`` gets no gradient."""

    @staticmethod
    def forward(ctx, current: th.Tensor, target: th.Tensor) -> th.Tensor:  # type: ignore[override]
        n_quantiles = current.shape[-1]
        taus = ((th.arange(n_quantiles, device=current.device, dtype=current.dtype) + 0.5) / n_quantiles).unsqueeze(-1)
        # u = target - current, shaped (..., N, N')
        delta = target.unsqueeze(-2) - current.unsqueeze(-1)
        clipped = delta.clamp(-1.0, 1.0)  # c = d huber / du
        huber = clipped * th.add(delta, clipped, alpha=-0.5)  # huber(u) = c (u - c / 2)
        weight = th.where(delta < 0, 1.0 - taus, taus)  # |tau - 1{u < 0}|
        scale = n_quantiles / delta.numel()  # sum over the online quantiles, mean over the rest
        ctx.save_for_backward(th.linalg.vecdot(weight, clipped, dim=-1).mul_(-scale))
        return th.vdot(weight.reshape(-1), huber.reshape(-1)) * scale

    @staticmethod
    def backward(ctx, grad_output: th.Tensor) -> tuple[th.Tensor, None]:  # type: ignore[override]
        (grad_current,) = ctx.saved_tensors
        return grad_output * grad_current, None


def quantile_huber_loss(current_quantiles: th.Tensor, target_quantiles: th.Tensor) -> th.Tensor:
    """
    ``mean_{batch, critics, k} sum_j |tau_hat_j - 1{u_jk < 0}| huber_1(u_jk)``, ``u_jk = target_k - current_j``.

    :param current_quantiles: ``(batch, n_critics, N)`` (or ``(batch, N)``)
    :param target_quantiles: ``(batch, 1, N')`` or ``(batch, n_critics, N')`` (or ``(batch, N')``); no gradient
    :return: Scalar loss
    """
    if current_quantiles.ndim != target_quantiles.ndim:
        raise ValueError(f"current_quantiles has {current_quantiles.ndim} dims, target_quantiles {target_quantiles.ndim}")
    return _QuantileHuberLoss.apply(current_quantiles, target_quantiles.detach())


def quantile_td_targets(
    next_quantiles: th.Tensor, target: SoftTDTarget, top_quantiles_to_drop: int | None = None
) -> th.Tensor:
    """
    Target quantiles ``r + gamma (1 - d) (q'_j - alpha log pi(a'|s'))``.

    ``q'_j`` is the per-quantile minimum over the target critics, or, with ``top_quantiles_to_drop``,
    TQC's truncated mixture: all critics' quantiles pooled and sorted, the top
    ``top_quantiles_to_drop * n_critics`` dropped.

    :param next_quantiles: Target critics' quantiles at the next state, ``(batch, n_critics, N)``
    :param target: The shared parts of the soft TD target
    :param top_quantiles_to_drop: None for the twin minimum, else quantiles dropped per critic
    :return: ``(batch, 1, n_target_quantiles)``, broadcastable against ``(batch, n_critics, N)``
    """
    if top_quantiles_to_drop is None:
        pooled = next_quantiles.min(dim=1).values
    else:
        batch, n_critics, n_quantiles = next_quantiles.shape
        pooled = th.sort(next_quantiles.reshape(batch, -1), dim=1).values
        pooled = pooled[:, : n_critics * (n_quantiles - top_quantiles_to_drop)]
    return target.of(pooled).unsqueeze(1)


class QuantileReturns(ReturnDistribution):
    """
    The quantile critic type: each critic outputs ``n_quantiles`` quantiles at the fixed levels
    ``tau_hat_j = (2j + 1) / 2N``, trained with the quantile Huber loss.

    :param n_quantiles: Quantiles per critic (>= 2)
    :param top_quantiles_to_drop: None takes the per-quantile twin minimum in the target; an
        integer k pools the critics' quantiles and drops the top k per critic (TQC), and the actor
        then takes the mean over the critics, as TQC does
    """

    options: ClassVar[tuple[str, ...]] = ("n_quantiles", "top_quantiles_to_drop")

    def __init__(self, n_quantiles: int = 25, top_quantiles_to_drop: int | None = None) -> None:
        if not is_positive_int(n_quantiles) or n_quantiles < 2:
            raise ValueError(f"n_quantiles must be an integer >= 2, got {n_quantiles!r}")
        if top_quantiles_to_drop is not None and not (
            is_non_negative_int(top_quantiles_to_drop) and top_quantiles_to_drop < n_quantiles
        ):
            raise ValueError(
                f"top_quantiles_to_drop must be None or an integer in [0, n_quantiles={n_quantiles}), "
                f"got {top_quantiles_to_drop!r}"
            )
        self.n_quantiles = n_quantiles
        self.top_quantiles_to_drop = top_quantiles_to_drop

    @staticmethod
    def output_dim(n_quantiles: int) -> int:
        return n_quantiles

    def moments(self, out: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and population std across the quantiles."""
        return out.mean(dim=-1), out.std(dim=-1, unbiased=False)

    def loss(self, out: th.Tensor, next_out: th.Tensor, target: SoftTDTarget, std_bar: th.Tensor) -> th.Tensor:
        with th.no_grad():
            targets = quantile_td_targets(next_out, target, self.top_quantiles_to_drop)
        return quantile_huber_loss(out, targets)

    def risk_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        """The distorted expectation ``sum_j w_j q_j`` (the mean when neutral); ``mean_std``: mean - lambda std."""
        if risk.kind == "neutral":
            return out.mean(dim=-1)
        if risk.kind == "mean_std":
            mean, std = self.moments(out)
            return mean + risk.std_coefficient * std
        return out @ risk.quantile_weights(out.shape[-1]).to(out.device)

    def policy_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        if self.top_quantiles_to_drop is not None:
            return self.risk_value(out, risk).mean(dim=1, keepdim=True)
        return super().policy_value(out, risk)
