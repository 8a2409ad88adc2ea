"""
The quantile critic (Ma et al. 2020, DSAC; QR-DQN's quantile regression): its formulas and its
:class:`QuantileReturns` type.

The quantile Huber loss (kappa = 1, midpoints ``tau_hat_j = (2j + 1) / 2N``, asymmetric weights
``|tau_hat_j - 1{u < 0}|``) is the formula of sb3-contrib's ``quantile_huber_loss`` with
``sum_over_quantiles=True`` (summed over the online quantiles, averaged over the rest, as QR-DQN
and Ma et al.). It is not reused as it is: autograd through it keeps a dozen
``(batch, critics, N, N')`` tensors for the backward pass, which made the quantile update 1.6x
slower than the Gaussian one here. :func:`quantile_huber_loss` computes the value and its
closed-form gradient without any ``(N, N')`` pairwise tensor: with the targets sorted, the pairs
of each online quantile ``q_j`` fall into four runs of targets (``u < -1``, ``-1 <= u < 0``,
``0 <= u < 1``, ``u >= 1``) found by one ``searchsorted``, and the loss's sums over each run are
closed forms in the run's count and its prefix sums of ``t`` and ``t^2`` (float64). The tests
check value and gradient against sb3-contrib's function and the pairwise formula.
"""

from typing import ClassVar

import torch as th

from sb3_dsac.common.checks import is_non_negative_int, is_positive_int
from sb3_dsac.common.distribution import ReturnDistribution, SoftTDTarget
from sb3_dsac.common.risk import RiskMeasure

__all__ = ["QuantileReturns", "quantile_huber_loss", "quantile_td_targets"]


def _sums_over_target_runs(current: th.Tensor, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    ``sum_k |tau_j - 1{u_jk < 0}| huber(u_jk)`` and ``sum_k |tau_j - 1{u_jk < 0}| clip(u_jk, -1, 1)`` for
    every online quantile ``j``, ``u_jk = target_k - current_j``, in float64, from the sorted targets.

    The four runs of sorted targets, by ``u``: ``u < -1`` (huber ``-u - 1/2``, clip -1, weight
    ``1 - tau``), ``-1 <= u < 0`` (``u^2 / 2``, ``u``, ``1 - tau``), ``0 <= u < 1`` (``u^2 / 2``,
    ``u``, ``tau``), ``u >= 1`` (``u - 1/2``, 1, ``tau``); both pieces agree at every boundary, so
    where a target equal to a boundary goes does not matter.
    """
    lead = th.broadcast_shapes(current.shape[:-1], target.shape[:-1])
    n_quantiles, n_targets = current.shape[-1], target.shape[-1]
    q = current.detach().double().expand(*lead, n_quantiles).contiguous()  # the critics' output is a transposed view
    t = th.sort(target.double(), dim=-1).values.expand(*lead, n_targets).contiguous()
    # prefix[..., 0, i] and prefix[..., 1, i]: the sums of the i smallest targets and of their squares
    prefix = th.stack([t, t.square()], dim=-2).cumsum(-1)
    prefix = th.cat([prefix.new_zeros(*lead, 2, 1), prefix], dim=-1)
    # Run boundaries: the number of targets below q - 1, below q and below q + 1
    bounds = th.searchsorted(t, th.cat([q - 1.0, q, q + 1.0], dim=-1))
    at = th.gather(prefix, -1, bounds.unsqueeze(-2).expand(*lead, 2, 3 * n_quantiles))
    s_a, s_b, s_c = at[..., 0, :].split(n_quantiles, dim=-1)
    s2_a, s2_b, s2_c = at[..., 1, :].split(n_quantiles, dim=-1)
    below_1, below_0, below_p1 = bounds.to(t.dtype).split(n_quantiles, dim=-1)
    s_all = prefix[..., 0, -1:]

    # Sums of u and u^2 / 2 over a run [i, i') of n targets: S - n q and (S2 - 2 q S + n q^2) / 2
    def half_square(s2: th.Tensor, s1: th.Tensor, n: th.Tensor) -> th.Tensor:
        return 0.5 * (s2 - 2.0 * q * s1 + n * q.square())

    n_mid_neg, n_mid_pos, n_above = below_0 - below_1, below_p1 - below_0, n_targets - below_p1
    huber_neg = below_1 * (q - 0.5) - s_a + half_square(s2_b - s2_a, s_b - s_a, n_mid_neg)
    huber_pos = half_square(s2_c - s2_b, s_c - s_b, n_mid_pos) + (s_all - s_c) - n_above * (q + 0.5)
    clip_neg = -below_1 + (s_b - s_a) - n_mid_neg * q
    clip_pos = (s_c - s_b) - n_mid_pos * q + n_above
    taus = (th.arange(n_quantiles, device=q.device, dtype=q.dtype) + 0.5) / n_quantiles
    weighted_huber = (1.0 - taus) * huber_neg + taus * huber_pos
    weighted_clip = (1.0 - taus) * clip_neg + taus * clip_pos
    return weighted_huber, weighted_clip


class _QuantileHuberLoss(th.autograd.Function):
    """Value and gradient of the quantile Huber loss; ``target`` gets no gradient."""

    @staticmethod
    def forward(ctx, current: th.Tensor, target: th.Tensor) -> th.Tensor:  # type: ignore[override]
        weighted_huber, weighted_clip = _sums_over_target_runs(current, target)
        # Summed over the online quantiles, averaged over the targets and the leading dimensions
        scale = 1.0 / (weighted_huber[..., 0].numel() * target.shape[-1])
        grad = (weighted_clip * -scale).to(current.dtype)  # d u / d current = -1
        if grad.shape != current.shape:  # targets with more leading dimensions than current
            grad = grad.sum_to_size(current.shape)
        ctx.save_for_backward(grad)
        return (weighted_huber.sum() * scale).to(current.dtype)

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
