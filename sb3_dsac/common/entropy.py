"""The entropy coefficient (temperature) alpha of SAC-style algorithms, as one object."""

import math

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dsac.common.checks import is_positive_number
from sb3_dsac.common.optim import optimizer_step

#: ``entropy_units`` values: where ``log pi`` is measured. ``"squashed"``: SB3's tanh-squashed
#: actions in [-1, 1] (SB3 SAC); ``"env"``: the environment's actions, rescaled to its bounds (DSAC-T)
ENTROPY_UNITS = ("squashed", "env")


def log_prob_shift(action_space: spaces.Box, entropy_units: str) -> float:
    """
    What to add to SB3's ``log pi`` (of the squashed action in [-1, 1]) to measure it in ``entropy_units``.

    ``"squashed"``: 0. ``"env"``: ``-sum log((high - low) / 2)``, the log-Jacobian of the rescaling
    to the environment's bounds, as the DSAC-T reference's ``TanhGaussDistribution`` subtracts it.
    On Humanoid (17 actions bounded by +-0.4) that is +15.58, so the entropy bonus ``-alpha log pi``
    is ``15.58 alpha`` lower per step than in SB3's units.
    """
    if entropy_units not in ENTROPY_UNITS:
        raise ValueError(f"entropy_units must be one of {ENTROPY_UNITS}, got {entropy_units!r}")
    if entropy_units == "squashed":
        return 0.0
    half_widths = (action_space.high.astype(np.float64) - action_space.low.astype(np.float64)) / 2.0
    return -float(np.log(half_widths).sum())


def is_learned(ent_coef: object) -> bool:
    """Whether an ``ent_coef`` argument asks for a learned alpha (``"auto"``, ``"auto_<x>"``), as in SB3's SAC."""
    return isinstance(ent_coef, str) and ent_coef.startswith("auto")


def initial_ent_coef(ent_coef: object) -> float | None:
    """
    The initial alpha of an ``ent_coef`` argument, None if invalid: a float (or its text, ``"0.1"``, which
    SB3's SAC takes as ``float(ent_coef)``), ``"auto"`` (1) or ``"auto_<x>"`` (x).
    """
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return 1.0
        if is_learned(ent_coef) and not ent_coef.startswith("auto_"):
            return None  # "autox", "auto-0.1"
        try:
            value = float(ent_coef.removeprefix("auto_"))
        except ValueError:
            return None
        return value if math.isfinite(value) and value > 0 else None
    return float(ent_coef) if is_positive_number(ent_coef) else None  # type: ignore[arg-type]


class EntropyCoefficient:
    """
    alpha = ``exp(log_ent_coef)``, fixed or learned by SAC's dual update toward a target entropy.

    The dual step (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications", eq. 18)
    minimises ``-log_alpha * (log pi + target_entropy)`` over a batch, exactly as SB3's SAC.
    :meth:`set` hands alpha to an outside driver (a controller callback): the tensor is filled in
    place, so its optimiser and saving stay valid, and the dual step stays off until :meth:`unfreeze`.
    That switch, :attr:`frozen`, is a plain bool: reading it never waits for a device.

    :param ent_coef: A float or its text (fixed alpha), ``"auto"`` (learned, starting at 1) or ``"auto_<x>"``
        (learned, starting at x)
    :param target_entropy: Target entropy of the dual update
    :param learning_rate: Adam learning rate of the dual update
    :param device: Device of the tensor
    """

    def __init__(self, ent_coef: str | float, target_entropy: float, learning_rate: float, device: th.device | str = "cpu"):
        init_value = initial_ent_coef(ent_coef)
        if init_value is None:
            raise ValueError(f"ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>', got {ent_coef!r}")
        self.ent_coef = ent_coef
        self.target_entropy = float(target_entropy)
        learned = is_learned(ent_coef)
        self.log_ent_coef = th.full((1,), math.log(init_value), device=device, requires_grad=learned)
        # fused: one kernel per step, a third of the foreach loop's cost on a single scalar
        self.optimizer = th.optim.Adam([self.log_ent_coef], lr=learning_rate, fused=True) if learned else None
        #: True while an outside driver holds alpha (DSAC saves it as the plain attribute ``ent_coef_frozen``)
        self.frozen = False

    @property
    def value(self) -> float:
        """alpha, as a float (one host sync)."""
        return float(self.log_ent_coef.detach().exp().item())

    def tensor(self) -> th.Tensor:
        """alpha as a ``(1,)`` tensor without gradient, for the losses."""
        return self.log_ent_coef.detach().exp()

    @property
    def frozen_flag(self) -> "SavedFrozenFlag":
        """Where ``load`` puts the flag of files that kept it as the tensor ``temperature.frozen_flag``."""
        return SavedFrozenFlag(self)

    @property
    def learns(self) -> bool:
        """Whether the dual update is driving alpha."""
        return self.optimizer is not None and not self.frozen

    def set(self, value: float) -> None:
        """Set alpha (a finite float > 0) and switch the dual update off."""
        if not is_positive_number(value):
            raise ValueError(f"ent_coef value must be a finite float > 0, got {value!r}")
        with th.no_grad():
            self.log_ent_coef.fill_(math.log(float(value)))
        self.frozen = True

    def unfreeze(self) -> None:
        """Let the dual update drive alpha again, from its current value."""
        if self.optimizer is None:
            raise ValueError(f"ent_coef={self.ent_coef!r} is fixed: only a model built with ent_coef='auto' learns alpha")
        self.frozen = False

    def update(self, log_prob: th.Tensor) -> th.Tensor:
        """
        One dual step on a batch of ``log pi(a|s)`` (no gradient to the actor) when alpha is learned.

        :return: The dual loss, detached (0 when alpha is not learned)
        """
        if not self.learns:
            return th.zeros((), device=self.log_ent_coef.device)
        assert self.optimizer is not None
        # loss = -mean(log_alpha (log pi + H)) is linear in log_alpha: its gradient is written out
        # rather than built by autograd (a graph, a backward pass) for one scalar per update
        excess = log_prob.detach().mean() + self.target_entropy
        self.log_ent_coef.grad = -excess.reshape(1)
        loss = -(self.log_ent_coef.detach() * excess).reshape(())
        optimizer_step(self.optimizer)
        return loss


class SavedFrozenFlag:
    """
    The dual update's switch as development files before 0.2.0 saved it: the tensor
    ``temperature.frozen_flag``, which SB3's ``load`` restores by assigning its ``.data`` (on the
    model's device). Assigning here sets the plain :attr:`EntropyCoefficient.frozen` instead.
    """

    def __init__(self, owner: EntropyCoefficient) -> None:
        self._owner = owner

    @property
    def data(self) -> th.Tensor:
        return th.tensor(self._owner.frozen)

    @data.setter
    def data(self, value: th.Tensor) -> None:
        self._owner.frozen = bool(value)
