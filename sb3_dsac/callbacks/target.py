"""
What an alpha controller may read from and set on a model: one declared interface, with one
adapter for DSAC and one for SB3 ``SAC`` / sb3-contrib ``TQC``.
"""

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_dsac.common.entropy import EntropyCoefficient, log_prob_shift

#: Name of the model attribute that carries a controller's state through save/load.
STATE_ATTRIBUTE = "alpha_controller_state"


class AlphaTarget(ABC):
    """
    A model as an alpha controller sees it: alpha, the signals of ``V``, and the controller's saved state.

    :param model: The algorithm the controller drives
    """

    def __init__(self, model: BaseAlgorithm) -> None:
        self.model = model

    @property
    @abstractmethod
    def alpha(self) -> float:
        """The entropy coefficient the next update uses."""

    @abstractmethod
    def set_alpha(self, value: float) -> None:
        """Set alpha and keep the model's own dual update from moving it."""

    @property
    def reward_scale(self) -> float:
        """The factor the critic applies to rewards (its units)."""
        return 1.0

    @property
    def log_prob_shift(self) -> float:
        """What to add to the actor's ``log pi`` to measure it in the critic's units (DSAC's ``entropy_units``)."""
        return 0.0

    @property
    def n_updates(self) -> int:
        return int(self.model._n_updates)

    @property
    def learning_starts(self) -> int:
        return int(getattr(self.model, "learning_starts", 0))

    @abstractmethod
    def update_signal(self, source: str, n_new: int) -> Sequence[float]:
        """
        The per-update values of ``"return"`` (predicted return variance), ``"return_mean"`` (the
        critic's mean return) or ``"critic_loss"`` for the last ``n_new`` gradient steps (fewer if
        the model kept fewer).
        """

    def has_signal(self, source: str) -> bool:
        """Whether the model gives the per-update values of ``source`` (``"reward"`` comes from the env)."""
        return True

    @property
    def controller_state(self) -> dict[str, Any] | None:
        """The controller state the model carries, as the plain dict that files keep (None if none)."""
        state = getattr(self.model, STATE_ATTRIBUTE, None)
        return None if state is None else dict(state)

    @controller_state.setter
    def controller_state(self, state: Mapping[str, Any]) -> None:
        """Hand the model the controller's state (a :class:`~sb3_dsac.callbacks.alpha.ControllerState`)."""
        setattr(self.model, STATE_ATTRIBUTE, state)


class DSACTarget(AlphaTarget):
    """DSAC: its :class:`~sb3_dsac.common.entropy.EntropyCoefficient`, ``reward_scale`` and ``update_stats``."""

    @property
    def alpha(self) -> float:
        return self.model.temperature.value  # type: ignore[attr-defined]

    def set_alpha(self, value: float) -> None:
        self.model.temperature.set(value)  # type: ignore[attr-defined]

    @property
    def reward_scale(self) -> float:
        return float(self.model.reward_scale)  # type: ignore[attr-defined]

    @property
    def log_prob_shift(self) -> float:
        return log_prob_shift(self.model.action_space, self.model.entropy_units)  # type: ignore[arg-type, attr-defined]

    def update_signal(self, source: str, n_new: int) -> Sequence[float]:
        stats = self.model.update_stats  # type: ignore[attr-defined]
        history = {"return": stats.return_variance, "return_mean": stats.q_mean, "critic_loss": stats.critic_loss}[source]
        return [history[-i] for i in range(min(n_new, len(history)), 0, -1)]


class SB3Target(AlphaTarget):
    """
    SB3 ``SAC`` and sb3-contrib ``TQC``: ``log_ent_coef`` (learned) or ``ent_coef_tensor`` (fixed).

    Their tensor is filled in place (never replaced: that would detach it from its optimiser and
    break loading). Their dual update cannot be switched off from outside, so the controllers fill
    it again before every ``train()``; with ``ent_coef="auto"`` and ``gradient_steps > 1`` the dual
    step can still nudge alpha between the gradient steps of one ``train()`` call: give SAC / TQC a
    float ``ent_coef`` when a controller drives it. Their critic loss is one mean per ``train()``.
    """

    def __init__(self, model: BaseAlgorithm) -> None:
        super().__init__(model)
        if getattr(model, "log_ent_coef", None) is None and not hasattr(model, "ent_coef_tensor"):
            raise TypeError(
                f"{type(model).__name__} has no entropy coefficient: use an alpha controller with DSAC, SAC or TQC"
            )

    @property
    def alpha(self) -> float:
        log_ent_coef = getattr(self.model, "log_ent_coef", None)
        if log_ent_coef is not None:
            return float(log_ent_coef.detach().exp().item())
        return float(self.model.ent_coef_tensor.item())  # type: ignore[attr-defined]

    def set_alpha(self, value: float) -> None:
        with th.no_grad():
            log_ent_coef = getattr(self.model, "log_ent_coef", None)
            if log_ent_coef is not None:
                log_ent_coef.fill_(math.log(value))
            else:
                self.model.ent_coef_tensor.fill_(value)  # type: ignore[attr-defined]

    def has_signal(self, source: str) -> bool:
        return source not in ("return", "return_mean")

    def update_signal(self, source: str, n_new: int) -> Sequence[float]:
        if not self.has_signal(source):
            raise ValueError(
                f"variance_source='return' needs a distributional critic (DSAC); {type(self.model).__name__} has none: "
                "use variance_source='reward' or 'critic_loss'"
            )
        value = self.model.logger.name_to_value.get("train/critic_loss")
        return [] if n_new <= 0 or value is None else [float(value)]


def alpha_target(model: BaseAlgorithm) -> AlphaTarget:
    """The adapter of a DSAC, SAC or TQC model."""
    if isinstance(getattr(model, "temperature", None), EntropyCoefficient):
        return DSACTarget(model)
    return SB3Target(model)
