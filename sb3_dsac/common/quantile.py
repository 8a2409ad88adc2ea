"""
The quantile critic's formulas (Ma et al. 2020, DSAC; QR-DQN's quantile regression).

The quantile Huber loss (kappa = 1, midpoints ``tau_hat_j = (2j + 1) / 2N``, asymmetric weights
``|tau_hat_j - 1{u < 0}|``) is the formula of sb3-contrib's ``quantile_huber_loss`` with
``sum_over_quantiles=True`` (summed over the online quantiles, averaged over the rest, as QR-DQN
and Ma et al.). It is not reused as it is: autograd through it keeps a dozen
``(batch, critics, N, N')`` tensors for the backward pass, which made the quantile update 1.6x
slower than the Gaussian one here. :func:`quantile_huber_loss` computes the value and its
closed-form gradient in one pass; the tests check both against sb3-contrib's function.
"""

import torch as th

__all__ = ["quantile_huber_loss", "quantile_td_targets"]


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
    next_quantiles: th.Tensor,
    next_log_prob: th.Tensor,
    rewards: th.Tensor,
    dones: th.Tensor,
    discounts: th.Tensor | float,
    ent_coef: th.Tensor,
    top_quantiles_to_drop: int | None = None,
) -> th.Tensor:
    """
    Target quantiles ``r + gamma (1 - d) (q'_j - alpha log pi(a'|s'))``.

    ``q'_j`` is the per-quantile minimum over the target critics, or, with ``top_quantiles_to_drop``,
    TQC's truncated mixture: all critics' quantiles pooled and sorted, the top
    ``top_quantiles_to_drop * n_critics`` dropped.

    :param next_quantiles: Target critics' quantiles at the next state, ``(batch, n_critics, N)``
    :param next_log_prob: ``log pi(a'|s')``, ``(batch, 1)``
    :param rewards: Rewards, already multiplied by the reward scale, ``(batch, 1)``
    :param dones: Terminal flags, ``(batch, 1)``
    :param discounts: ``gamma`` or per-transition discounts, ``(batch, 1)``
    :param ent_coef: The entropy coefficient alpha
    :param top_quantiles_to_drop: None for the twin minimum, else quantiles dropped per critic
    :return: ``(batch, 1, n_target_quantiles)``, broadcastable against ``(batch, n_critics, N)``
    """
    if top_quantiles_to_drop is None:
        pooled = next_quantiles.min(dim=1).values
    else:
        batch, n_critics, n_quantiles = next_quantiles.shape
        pooled = th.sort(next_quantiles.reshape(batch, -1), dim=1).values
        pooled = pooled[:, : n_critics * (n_quantiles - top_quantiles_to_drop)]
    targets = rewards + (1.0 - dones) * discounts * (pooled - ent_coef * next_log_prob)
    return targets.unsqueeze(1)
