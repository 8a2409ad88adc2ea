"""
Risk measures of the actor objective (Ma et al. 2020, "DSAC: Distributional Soft Actor Critic for
Risk-Sensitive Reinforcement Learning", https://arxiv.org/abs/2004.14547).

The actor maximises a distorted expectation of each critic's return distribution instead of its
mean. Distortions act on quantile levels as in IQN (Dabney et al. 2018): a measure maps a uniform
level ``tau`` to ``beta(tau)`` and the value is ``E_tau[F^-1(beta(tau))]``. This module parses a
measure and gives its quantile weights and its Gaussian closed form; each critic type applies them
(``risk_value`` of :mod:`sb3_dsac.common.gaussian` and :mod:`sb3_dsac.common.quantile`).

| spec | beta(tau) | quantile critic | Gaussian critic (closed form) |
|---|---|---|---|
| ``"neutral"`` | tau | mean of the quantiles | mu |
| ``"cvar_<eta>"``, eta in (0, 1] | eta tau | mean of the lowest eta fraction | mu - sigma phi(Phi^-1(eta)) / eta |
| ``"wang_<eta>"`` (eta < 0: risk-averse) | Phi(Phi^-1(tau) + eta) | weighted quantiles | mu + eta sigma |
| ``"mean_std_<lambda>"`` | (not a distortion) | mean - lambda std of the quantiles | mu - lambda sigma |
"""

import math
from dataclasses import dataclass
from functools import lru_cache

import torch as th

RISK_SPECS = ("neutral", "cvar_<eta in (0, 1]>", "wang_<eta>", "mean_std_<lambda>")


def _normal_cdf(x: th.Tensor) -> th.Tensor:
    return 0.5 * (1.0 + th.erf(x / math.sqrt(2.0)))


def _normal_icdf(p: th.Tensor) -> th.Tensor:
    return math.sqrt(2.0) * th.erfinv(2.0 * p - 1.0)


@dataclass(frozen=True)
class RiskMeasure:
    """
    A parsed risk measure; build it with :meth:`parse`.

    :param kind: ``"neutral"``, ``"cvar"``, ``"wang"`` or ``"mean_std"``
    :param param: eta (cvar, wang) or lambda (mean_std); 0 for neutral
    """

    kind: str
    param: float = 0.0

    @classmethod
    def parse(cls, spec: str) -> "RiskMeasure":
        """Parse ``"neutral"``, ``"cvar_0.1"``, ``"wang_-0.75"``, ``"mean_std_0.5"``; raise naming what is allowed."""
        error = ValueError(f"risk must be one of {RISK_SPECS}, got {spec!r}")
        if not isinstance(spec, str):
            raise error
        if spec == "neutral":
            return cls("neutral")
        for kind in ("mean_std", "cvar", "wang"):
            if spec.startswith(kind + "_"):
                try:
                    param = float(spec[len(kind) + 1 :])
                except ValueError:
                    raise error from None
                if not math.isfinite(param) or (kind == "cvar" and not 0.0 < param <= 1.0):
                    raise error
                return cls(kind, param)
        raise error

    @property
    def spec(self) -> str:
        return "neutral" if self.kind == "neutral" else f"{self.kind}_{self.param:g}"

    @lru_cache(maxsize=8)  # noqa: B019 (a frozen dataclass: few instances, hashable)
    def quantile_weights(self, n_quantiles: int) -> th.Tensor:
        """
        Weights of ``n_quantiles`` equally spaced quantiles (midpoints ``(2j + 1) / 2N``) for a distortion:
        ``w_j = g((j + 1) / N) - g(j / N)`` with ``g = beta^-1`` the distorted CDF of levels.
        """
        if self.kind == "mean_std":
            raise ValueError("mean_std is not a distortion: it has no quantile weights")
        edges = th.linspace(0.0, 1.0, n_quantiles + 1, dtype=th.float64)
        if self.kind == "neutral":
            cdf = edges
        elif self.kind == "cvar":
            cdf = (edges / self.param).clamp(max=1.0)
        else:  # wang: beta^-1(u) = Phi(Phi^-1(u) - eta)
            cdf = _normal_cdf(_normal_icdf(edges) - self.param)
        return (cdf[1:] - cdf[:-1]).float()

    @property
    def std_coefficient(self) -> float:
        """``c`` in ``mean + c std``: the closed form of every measure for a Gaussian return, and ``mean_std``'s own."""
        if self.kind == "neutral":
            return 0.0
        if self.kind == "mean_std":
            return -self.param
        if self.kind == "wang":
            return self.param
        # cvar: E[X | X <= q_eta] = mu - sigma phi(Phi^-1(eta)) / eta
        z = _normal_icdf(th.tensor(self.param, dtype=th.float64))
        density = th.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        return -float(density / self.param) if self.param < 1.0 else 0.0
