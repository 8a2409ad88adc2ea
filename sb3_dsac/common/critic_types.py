"""The critic types DSAC can build, by the name its ``critic_type`` argument takes."""

from sb3_dsac.common.distribution import ReturnDistribution
from sb3_dsac.common.gaussian import GaussianReturns
from sb3_dsac.common.quantile import QuantileReturns

CRITIC_TYPES: dict[str, type[ReturnDistribution]] = {
    "gaussian": GaussianReturns,
    "quantile": QuantileReturns,
}


def check_critic_type(critic_type: str) -> type[ReturnDistribution]:
    """The class of a critic type, or a ``ValueError`` naming the allowed values."""
    if critic_type not in CRITIC_TYPES:
        raise ValueError(f"critic_type must be one of {tuple(CRITIC_TYPES)}, got {critic_type!r}")
    return CRITIC_TYPES[critic_type]
