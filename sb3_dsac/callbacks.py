"""
The alpha controllers of "Distributional Soft Actor-Critic with Adaptive Entropy Regularization".

Each controller is an SB3 callback that, once per epoch, measures the variance ``V`` of a
signal (eq. 21) and moves the entropy coefficient alpha by its rule (eqs. 17-20, Algorithm 1),
clamped to ``[alpha_min, alpha_max]``. The adjustment runs in ``_on_rollout_end``, right before
each ``train()``, so the update that follows uses the new alpha; while a controller drives alpha
the dual (target-entropy) update is off.

The ``"reward"`` and ``"critic_loss"`` sources also work on SB3 ``SAC`` and sb3-contrib ``TQC``.
"""

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac.common.checks import check_non_negative, check_positive, is_finite_number, is_positive_int

#: The signals whose variance a controller can follow.
VARIANCE_SOURCES = ("return", "reward", "critic_loss")
#: Name of the model attribute that carries the controller state through save/load.
STATE_ATTRIBUTE = "alpha_controller_state"


def population_variance(values: Iterable[float]) -> float:
    """
    Eq. 21: ``V = 1/n sum_j (X_j - mean(X))^2`` (population variance, ``ddof=0``).

    :param values: The last ``n`` values of the signal
    :return: ``V``, or ``nan`` for fewer than two values
    """
    array = np.asarray(list(values), dtype=np.float64)
    return float(array.var()) if array.size >= 2 else float("nan")


def get_alpha(model: BaseAlgorithm) -> float:
    """The entropy coefficient of a DSAC, SAC or TQC model."""
    if hasattr(model, "ent_coef_value"):
        return float(model.ent_coef_value)
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if log_ent_coef is not None:
        return float(log_ent_coef.detach().exp().item())
    if hasattr(model, "ent_coef_tensor"):
        return float(model.ent_coef_tensor.item())
    raise TypeError(f"{type(model).__name__} has no entropy coefficient: use an alpha controller with DSAC, SAC or TQC")


def set_alpha(model: BaseAlgorithm, value: float) -> None:
    """
    Set the entropy coefficient and keep the dual update from moving it again.

    DSAC: :meth:`~sb3_dsac.DSAC.set_ent_coef`, which also switches its dual update off.
    SAC / TQC: the existing tensor is filled in place (never replaced: that would detach it from
    its optimiser and break loading). Their dual update cannot be switched off from outside, so
    the controllers fill it again before every ``train()``; with ``ent_coef="auto"`` and
    ``gradient_steps > 1`` the dual step can still nudge alpha between the gradient steps of one
    ``train()`` call: give SAC / TQC a float ``ent_coef`` when a controller drives it.
    """
    if hasattr(model, "set_ent_coef"):
        model.set_ent_coef(value)
        return
    with th.no_grad():
        log_ent_coef = getattr(model, "log_ent_coef", None)
        if log_ent_coef is not None:
            log_ent_coef.fill_(math.log(value))
        elif hasattr(model, "ent_coef_tensor"):
            model.ent_coef_tensor.fill_(value)
        else:
            raise TypeError(f"{type(model).__name__} has no entropy coefficient: use an alpha controller with DSAC, SAC or TQC")


#: Arguments every controller has; :attr:`AlphaController.rule_params` adds the rule's own.
BASE_PARAMS = ("variance_source", "window", "epoch_length", "initial_alpha", "alpha_min", "alpha_max", "v_low", "v_high")


class AlphaController(BaseCallback, ABC):
    """
    Base of the alpha controllers: the epoch cadence, the signal window, clamping, logging, state.

    :param variance_source: The signal of ``V``: ``"return"`` (the critic's predicted return
        variance; needs a distributional critic), ``"reward"`` (per-step rewards, times the model's
        ``reward_scale``) or ``"critic_loss"`` (the critic loss of each update)
    :param window: ``n`` of eq. 21: how many recent values of the signal ``V`` is computed over
    :param epoch_length: An epoch is this many env steps (int), or ``"episode"``: each episode end
    :param initial_alpha: alpha at the start of training; None: the model's current alpha.
        A model that carries the state of a controller of the same kind resumes instead.
    :param alpha_min: Lower clamp of alpha
    :param alpha_max: Upper clamp of alpha
    :param v_low: Lower bound of the target variance band
    :param v_high: Upper bound of the target variance band
    :param verbose: 1 prints each adjustment

    For ``"return"``, each value of the signal is already a variance (the batch mean of the
    predicted sigma^2 of one update), so ``V`` is its mean over the window; for ``"reward"`` and
    ``"critic_loss"``, ``V`` is eq. 21 over the window.
    """

    #: Names of the rule's own arguments (for :attr:`config`)
    rule_params: tuple[str, ...] = ()

    def __init__(
        self,
        variance_source: str = "return",
        window: int = 1000,
        epoch_length: int | str = 1000,
        initial_alpha: float | None = None,
        alpha_min: float = 1e-4,
        alpha_max: float = 1.0,
        v_low: float = 0.05,
        v_high: float = 0.5,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if variance_source not in VARIANCE_SOURCES:
            raise ValueError(f"variance_source must be one of {VARIANCE_SOURCES}, got {variance_source!r}")
        if not is_positive_int(window) or window < 2:
            raise ValueError(f"window must be an integer >= 2, got {window!r}")
        if epoch_length != "episode" and not is_positive_int(epoch_length):
            raise ValueError(f"epoch_length must be an integer >= 1 (env steps) or 'episode', got {epoch_length!r}")
        check_positive("alpha_min", alpha_min)
        check_positive("alpha_max", alpha_max)
        if alpha_min > alpha_max:
            raise ValueError(f"alpha_min must be <= alpha_max, got alpha_min={alpha_min!r} > alpha_max={alpha_max!r}")
        if initial_alpha is not None:
            check_positive("initial_alpha", initial_alpha)
        if not (is_finite_number(v_low) and is_finite_number(v_high)) or v_low >= v_high:
            raise ValueError(f"v_low must be < v_high (both finite), got v_low={v_low!r}, v_high={v_high!r}")
        self.variance_source = variance_source
        self.window = window
        self.epoch_length = epoch_length
        self.initial_alpha = initial_alpha
        self.alpha_min = alpha_min
        self.alpha_max = alpha_max
        self.v_low = v_low
        self.v_high = v_high
        self.state: dict[str, Any] = self._fresh_state()

    # --- The rule of each controller ----------------------------------------------------------

    @abstractmethod
    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        """
        The unclamped alpha after epoch ``epoch`` (1 for the first adjustment).

        :param alpha: alpha before this epoch
        :param variance: ``V`` of this epoch
        :param epoch: 1-based index of this epoch
        """

    def step(self, alpha: float, variance: float, epoch: int) -> float:
        """One epoch of the rule, clamped to ``[alpha_min, alpha_max]``."""
        return float(np.clip(self.next_alpha(alpha, variance, epoch), self.alpha_min, self.alpha_max))

    def in_band(self, variance: float) -> bool:
        return self.v_low <= variance <= self.v_high

    @property
    def config(self) -> dict[str, Any]:
        """The arguments of this controller; saved in its state, so a run records what drove it."""
        return {name: getattr(self, name) for name in (*BASE_PARAMS, *self.rule_params)}

    # --- Callback plumbing ------------------------------------------------------------------------

    def _fresh_state(self) -> dict[str, Any]:
        return {
            "kind": type(self).__name__,
            "epoch": 0,
            "alpha": None,
            "variance": float("nan"),
            "signal": deque(maxlen=self.window),
            "epoch_start": 0,
            "episodes": 0,
            "n_updates_seen": 0,
        }

    def _init_callback(self) -> None:
        if self.variance_source == "return" and not hasattr(self.model, "update_stats"):
            raise ValueError(
                f"variance_source='return' needs a distributional critic (DSAC); {type(self.model).__name__} has none: "
                "use variance_source='reward' or 'critic_loss'"
            )
        saved = getattr(self.model, STATE_ATTRIBUTE, None)
        if isinstance(saved, dict) and saved.get("kind") == type(self).__name__:
            # Resume: alpha is the model's; epoch, counters and signal window continue
            self.state = {**saved, "signal": deque(saved["signal"], maxlen=self.window)}
            alpha = get_alpha(self.model)
        else:
            self.state = self._fresh_state()
            alpha = self.initial_alpha if self.initial_alpha is not None else get_alpha(self.model)
            self.state["epoch_start"] = self.model.num_timesteps
            self.state["n_updates_seen"] = self.model._n_updates
        self.state["config"] = self.config
        # A run that restarted its step counter (reset_num_timesteps=True) starts a new epoch now
        self.state["epoch_start"] = min(self.state["epoch_start"], self.model.num_timesteps)
        self.state["n_updates_seen"] = min(self.state["n_updates_seen"], self.model._n_updates)
        alpha = float(np.clip(alpha, self.alpha_min, self.alpha_max))
        set_alpha(self.model, alpha)
        self.state["alpha"] = alpha
        setattr(self.model, STATE_ATTRIBUTE, self.state)

    def _on_step(self) -> bool:
        if self.variance_source == "reward":
            scale = float(getattr(self.model, "reward_scale", 1.0))
            self.state["signal"].extend((scale * np.asarray(self.locals["rewards"], dtype=np.float64)).ravel().tolist())
        if self.epoch_length == "episode":
            self.state["episodes"] += int(np.sum(self.locals["dones"]))
        return True

    def _collect_updates(self) -> None:
        """Append the statistics of the updates made since the last call."""
        n_new = self.model._n_updates - self.state["n_updates_seen"]
        if n_new <= 0:
            return
        self.state["n_updates_seen"] = self.model._n_updates
        stats = getattr(self.model, "update_stats", None)
        if stats is not None:
            history = stats.return_variance if self.variance_source == "return" else stats.critic_loss
            self.state["signal"].extend(history[-i] for i in range(min(n_new, len(history)), 0, -1))
        elif "train/critic_loss" in self.model.logger.name_to_value:
            # SB3 SAC / TQC: one mean critic loss per train() call
            self.state["signal"].append(float(self.model.logger.name_to_value["train/critic_loss"]))

    def _epoch_due(self) -> bool:
        if self.epoch_length == "episode":
            return self.state["episodes"] > 0
        return self.model.num_timesteps - self.state["epoch_start"] >= self.epoch_length

    def _on_rollout_end(self) -> None:
        if self.variance_source != "reward":
            self._collect_updates()
        if not self._epoch_due() or len(self.state["signal"]) < 2:
            # Re-assert alpha before this train(): SAC / TQC may run their own dual step
            set_alpha(self.model, self.state["alpha"])
            return
        signal = self.state["signal"]
        variance = float(np.mean(signal)) if self.variance_source == "return" else population_variance(signal)
        epoch = self.state["epoch"] + 1
        alpha = self.step(self.state["alpha"], variance, epoch)
        set_alpha(self.model, alpha)
        self.state.update(alpha=alpha, variance=variance, epoch=epoch, episodes=0, epoch_start=self.model.num_timesteps)
        self.logger.record("adapt/alpha", alpha)
        self.logger.record("adapt/variance", variance)
        self.logger.record("adapt/in_band", float(self.in_band(variance)))
        self.logger.record("adapt/epoch", epoch)
        if self.verbose >= 1:
            print(f"{type(self).__name__} epoch {epoch}: V={variance:.4g} alpha={alpha:.4g}")

    def _on_training_end(self) -> None:
        # rl-zoo3 calls this twice (and on callbacks a run never started): re-asserting alpha
        # and the state is idempotent
        if getattr(self, "model", None) is None:
            return
        set_alpha(self.model, self.state["alpha"])
        setattr(self.model, STATE_ATTRIBUTE, self.state)


def _safe_exp(exponent: float) -> float:
    """``exp`` that saturates instead of overflowing; the clamp to alpha_max follows anyway."""
    return math.exp(min(exponent, 700.0))


class LinearDecayAlpha(AlphaController):
    """
    Linear decay (eq. 17): ``alpha <- alpha - gamma_decay`` each epoch, whatever ``V``.

    :param gamma_decay: Decrement per epoch (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    rule_params = ("gamma_decay",)

    def __init__(self, gamma_decay: float = 1e-3, **kwargs: Any):
        check_non_negative("gamma_decay", gamma_decay)
        self.gamma_decay = gamma_decay
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        return alpha - self.gamma_decay


class ExponentialDecayAlpha(AlphaController):
    """
    Exponential decay (eq. 18, as written: compounding): ``alpha <- alpha * exp(-decay_rate * i)``
    at epoch ``i = 1, 2, ...``, whatever ``V``.

    :param decay_rate: lambda (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    rule_params = ("decay_rate",)

    def __init__(self, decay_rate: float = 1e-3, **kwargs: Any):
        check_non_negative("decay_rate", decay_rate)
        self.decay_rate = decay_rate
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        return alpha * _safe_exp(-self.decay_rate * epoch)


class LinearAdaptiveAlpha(AlphaController):
    """
    Linear variance-adaptive rule (eq. 19): ``V < V_low: alpha += beta (V_low - V)``;
    ``V > V_high: alpha -= beta (V - V_high)``; unchanged inside the band.

    :param beta: Gain (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    rule_params = ("beta",)

    def __init__(self, beta: float = 0.01, **kwargs: Any):
        check_non_negative("beta", beta)
        self.beta = beta
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        if variance < self.v_low:
            return alpha + self.beta * (self.v_low - variance)
        if variance > self.v_high:
            return alpha - self.beta * (variance - self.v_high)
        return alpha


class ExponentialAdaptiveAlpha(AlphaController):
    """
    Exponential variance-adaptive rule (eq. 20): ``V < V_low: alpha *= exp(beta (V_low - V))``;
    ``V > V_high: alpha *= exp(-beta (V - V_high))``; unchanged inside the band.

    :param beta: Gain (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    rule_params = ("beta",)

    def __init__(self, beta: float = 0.1, **kwargs: Any):
        check_non_negative("beta", beta)
        self.beta = beta
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        if variance < self.v_low:
            return alpha * _safe_exp(self.beta * (self.v_low - variance))
        if variance > self.v_high:
            return alpha * _safe_exp(-self.beta * (variance - self.v_high))
        return alpha


class MultiplicativeAlpha(AlphaController):
    """
    Algorithm 1: ``V > V_high: alpha *= beta_decay``; ``V < V_low: alpha *= beta_inc``;
    unchanged inside the band.

    :param beta_decay: Factor when the variance is too high, in (0, 1]
    :param beta_inc: Factor when the variance is too low, >= 1
    :param kwargs: See :class:`AlphaController`
    """

    rule_params = ("beta_decay", "beta_inc")

    def __init__(self, beta_decay: float = 0.99, beta_inc: float = 1.01, **kwargs: Any):
        if not is_finite_number(beta_decay) or not 0.0 < beta_decay <= 1.0:
            raise ValueError(f"beta_decay must be in (0, 1], got {beta_decay!r}")
        if not is_finite_number(beta_inc) or beta_inc < 1.0:
            raise ValueError(f"beta_inc must be >= 1, got {beta_inc!r}")
        self.beta_decay = beta_decay
        self.beta_inc = beta_inc
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int) -> float:
        if variance > self.v_high:
            return alpha * self.beta_decay
        if variance < self.v_low:
            return alpha * self.beta_inc
        return alpha




#: ``alpha_controller=dict(kind=..., **kwargs)`` names of the controllers.
CONTROLLERS: dict[str, type[AlphaController]] = {
    "linear_decay": LinearDecayAlpha,
    "exponential_decay": ExponentialDecayAlpha,
    "linear_adaptive": LinearAdaptiveAlpha,
    "exponential_adaptive": ExponentialAdaptiveAlpha,
    "multiplicative": MultiplicativeAlpha,
}


def make_alpha_controller(spec: dict[str, Any]) -> AlphaController:
    """
    Build a controller from ``dict(kind=<name>, **kwargs)``, the form of DSAC's ``alpha_controller``
    argument (a constructor argument, so rl-zoo3's Optuna sampler and ``-params`` can set it).

    :param spec: ``kind`` is one of :data:`CONTROLLERS`; every other key is a constructor argument
    """
    if not isinstance(spec, dict) or spec.get("kind") not in CONTROLLERS:
        raise ValueError(f"alpha_controller must be None or a dict with kind in {tuple(CONTROLLERS)}, got {spec!r}")
    kwargs = {key: value for key, value in spec.items() if key != "kind"}
    try:
        return CONTROLLERS[spec["kind"]](**kwargs)
    except TypeError as error:
        raise ValueError(f"alpha_controller={spec!r}: {error}") from None
