"""
SB3 callbacks of sb3-dsac: the paper's alpha controllers (:mod:`sb3_dsac.callbacks.alpha`) and
the overestimation meter (:mod:`sb3_dsac.callbacks.q_bias`).
"""

from sb3_dsac.callbacks.alpha import (
    BASE_PARAMS,
    CONTROLLERS,
    VARIANCE_SCALES,
    VARIANCE_SOURCES,
    AlphaController,
    ControllerState,
    ExponentialAdaptiveAlpha,
    ExponentialDecayAlpha,
    LinearAdaptiveAlpha,
    LinearDecayAlpha,
    MultiplicativeAlpha,
    make_alpha_controller,
    population_variance,
    window_second_moment,
    window_variance,
)
from sb3_dsac.callbacks.q_bias import QBiasCallback, soft_returns
from sb3_dsac.callbacks.target import STATE_ATTRIBUTE, AlphaTarget, alpha_target

__all__ = [
    "BASE_PARAMS",
    "CONTROLLERS",
    "STATE_ATTRIBUTE",
    "VARIANCE_SCALES",
    "VARIANCE_SOURCES",
    "AlphaController",
    "AlphaTarget",
    "ControllerState",
    "ExponentialAdaptiveAlpha",
    "ExponentialDecayAlpha",
    "LinearAdaptiveAlpha",
    "LinearDecayAlpha",
    "MultiplicativeAlpha",
    "QBiasCallback",
    "alpha_target",
    "make_alpha_controller",
    "population_variance",
    "soft_returns",
    "window_second_moment",
    "window_variance",
]
