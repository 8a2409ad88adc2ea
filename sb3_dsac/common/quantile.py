"""
The quantile critic (Ma et al. 2020, DSAC; QR-DQN's quantile regression): its formulas and its
:class:`QuantileReturns` type.

The quantile Huber loss (kappa = 1, midpoints ``tau_hat_j = (2j + 1) / 2N``, asymmetric weights
``|tau_hat_j - 1{u < 0}|``) is the formula of sb3-contrib's ``quantile_huber_loss`` with
``sum_over_quantiles=True``: summed over the online quantiles and averaged over the rest, as QR-DQN.
sb3-contrib's TQC calls it with ``sum_over_quantiles=False`` and Ma et al.'s code averages over the
online quantiles too, so this loss, and the logged ``train/critic_loss``, is ``N`` times theirs (25 by
default); under Adam, which divides the gradient by its own scale, the steps are nearly the same. sb3-contrib's
function is not reused as it is: autograd through it keeps a dozen
``(batch, critics, N, N')`` tensors for the backward pass, which made the quantile update much
slower than the Gaussian one. :func:`quantile_huber_loss` computes the value and its
gradient together in one pass over the pairs (:func:`_pairwise_sums`, the gradient is the
weighted clipped error), and ``torch.compile`` fuses that pass into one C++ loop that never
stores the pairs tensor (:func:`_sums`; eager where compilation is off or fails). The tests
check value and gradient against sb3-contrib's function and a float64 pairwise reference.
"""

import os
import warnings
from typing import Any, ClassVar

import torch as th

from sb3_dsac.common.checks import is_non_negative_int, is_positive_int
from sb3_dsac.common.distribution import ReturnDistribution, SoftTDTarget
from sb3_dsac.common.risk import RiskMeasure

__all__ = ["QuantileReturns", "quantile_huber_loss", "quantile_td_targets"]


def _pairwise_sums(current: th.Tensor, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    ``sum_k |tau_j - 1{u_jk < 0}| huber(u_jk)`` and ``sum_k |tau_j - 1{u_jk < 0}| clip(u_jk, -1, 1)`` for
    every online quantile ``j``, ``u_jk = target_k - current_j``, from the ``(..., N, N')`` pairs.

    With ``pos = clip(u, 0, 1)`` and ``neg = clip(u, -1, 0)`` (so ``clip(u, -1, 1) = pos + neg``), the
    Huber value is ``pos (u - pos / 2) + neg (u - neg / 2)`` and the weight is ``tau`` on the ``pos``
    part, ``1 - tau`` on the ``neg`` part; so no comparison, ``where`` or mask is needed.
    """
    n_quantiles = current.shape[-1]
    u = target.unsqueeze(-2) - current.unsqueeze(-1)
    pos, neg = u.clamp(0.0, 1.0), u.clamp(-1.0, 0.0)
    huber_pos, huber_neg = (pos * (u - 0.5 * pos)).sum(-1), (neg * (u - 0.5 * neg)).sum(-1)
    taus = (th.arange(n_quantiles, device=current.device, dtype=current.dtype) + 0.5) / n_quantiles
    return taus * huber_pos + (1.0 - taus) * huber_neg, taus * pos.sum(-1) + (1.0 - taus) * neg.sum(-1)


#: Pairs per piece of the eager computation: a piece's ``(rows, N, N')`` tensors stay in the CPU's cache
EAGER_PIECE_PAIRS = 1 << 15
#: Set ``SB3_DSAC_COMPILE=0`` to keep the quantile loss eager (no ``torch.compile``)
COMPILE_ENV = "SB3_DSAC_COMPILE"
_fused_sums: Any = None


def _eager_sums(current: th.Tensor, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """:func:`_pairwise_sums` over pieces of the leading dimension, each small enough to stay in the CPU's cache."""
    lead = th.broadcast_shapes(current.shape[:-1], target.shape[:-1])
    current, target = current.expand(*lead, current.shape[-1]), target.expand(*lead, target.shape[-1])
    if len(lead) == 0:
        return _pairwise_sums(current, target)
    rows = max(1, EAGER_PIECE_PAIRS * lead[0] // (current.numel() * target.shape[-1]))
    pieces = [_pairwise_sums(c, t) for c, t in zip(current.split(rows), target.split(rows), strict=True)]
    return th.cat([huber for huber, _ in pieces]), th.cat([clip for _, clip in pieces])


def _sums(current: th.Tensor, target: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    :func:`_pairwise_sums`, fused into one loop by ``torch.compile`` (one C++ kernel, where the eager
    pieces' ops each read and write the pairs tensor), else eager.

    The compilation happens at the first call (torch caches it on disk) and
    needs a C++ compiler; where it fails, a warning says why and the loss stays eager from then on.
    ``SB3_DSAC_COMPILE=0`` keeps it eager.
    """
    global _fused_sums
    if _fused_sums is None:
        enabled = os.environ.get(COMPILE_ENV, "1") != "0"
        _fused_sums = th.compile(_pairwise_sums) if enabled else False
    if _fused_sums is not False:
        try:
            return _fused_sums(current, target)
        except Exception as error:  # no compiler, an unsupported platform: any failure of compilation
            warnings.warn(
                f"sb3_dsac: torch.compile of the quantile loss failed ({type(error).__name__}: {error}); "
                f"using the eager loss (set {COMPILE_ENV}=0 to skip the attempt)",
                stacklevel=2,
            )
            _fused_sums = False
    return _eager_sums(current, target)


class _QuantileHuberLoss(th.autograd.Function):
    """Value and gradient of the quantile Huber loss; ``target`` gets no gradient."""

    @staticmethod
    def forward(ctx, current: th.Tensor, target: th.Tensor) -> th.Tensor:  # type: ignore[override]
        weighted_huber, weighted_clip = _sums(current.detach(), target)
        # Summed over the online quantiles, averaged over the targets and the leading dimensions
        scale = 1.0 / (weighted_huber[..., 0].numel() * target.shape[-1])
        grad = weighted_clip * -scale  # d u / d current = -1
        if grad.shape != current.shape:  # targets with more leading dimensions than current
            grad = grad.sum_to_size(current.shape)
        ctx.save_for_backward(grad)
        return weighted_huber.sum() * scale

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
        """Mean and population std across the quantiles (two passes: half the time of ``Tensor.std`` here)."""
        mean = out.mean(dim=-1)
        return mean, (out - mean.unsqueeze(-1)).square().mean(dim=-1).sqrt()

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
        return out @ risk.quantile_weights(out.shape[-1]).to(out)

    def policy_value(self, out: th.Tensor, risk: RiskMeasure) -> th.Tensor:
        if self.top_quantiles_to_drop is not None:
            return self.risk_value(out, risk).mean(dim=1, keepdim=True)
        return super().policy_value(out, risk)
