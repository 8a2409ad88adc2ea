"""
The quantile critic's formulas (Ma et al. 2020, DSAC; QR-DQN's quantile regression).

The quantile Huber loss (kappa = 1, midpoints ``tau_hat_j = (2j + 1) / 2N``, asymmetric weights
``|tau_hat_j - 1{u < 0}|``) is sb3-contrib's ``quantile_huber_loss``, reused as it is: it is
the same formula, already tested upstream, and TQC users get identical numerics. DSAC sums over
the online quantiles and averages over the target quantiles (QR-DQN / Ma et al.).
"""

import torch as th
from sb3_contrib.common.utils import quantile_huber_loss

__all__ = ["quantile_huber_loss", "quantile_td_targets"]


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
