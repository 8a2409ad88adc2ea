"""
The alpha controllers of "Distributional Soft Actor-Critic with Adaptive Entropy Regularization".

Each controller is an SB3 callback that, once per epoch, measures the variance ``V`` of a
signal (eq. 21) and moves the entropy coefficient alpha by its rule (eqs. 17-20, Algorithm 1),
clamped to ``[alpha_min, alpha_max]``. The adjustment runs in ``_on_rollout_end``, right before
each ``train()``, so the update that follows uses the new alpha; while a controller drives alpha
the dual (target-entropy) update is off. Epochs start once the model learns (``learning_starts``).

Direction: the paper's equations lower alpha when ``V`` is above the band and raise it below;
its abstract and conclusion read as the opposite ("high uncertainty, broad exploration"). The
controllers follow the equations.

The ``"reward"`` and ``"critic_loss"`` sources also work on SB3 ``SAC`` and sb3-contrib ``TQC``, and so do
the two decays, which never read ``V``, with any source.
A controller reaches the model only through :mod:`sb3_dsac.callbacks.target`.
"""

import inspect
import math
import warnings
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dsac.callbacks.target import AlphaTarget, alpha_target
from sb3_dsac.common.checks import check_non_negative, check_positive, is_finite_number, is_positive_int

#: The signals whose variance a controller can follow.
VARIANCE_SOURCES = ("return", "reward", "critic_loss")
#: How ``V`` is scaled before it is compared with the band.
VARIANCE_SCALES = ("relative", "peak", "mean_square", "absolute")


def population_variance(values: Iterable[float]) -> float:
    """
    Eq. 21: ``V = 1/n sum_j (X_j - mean(X))^2`` (population variance, ``ddof=0``).

    :param values: The last ``n`` values of the signal
    :return: ``V``, or ``nan`` for fewer than two values
    """
    array = np.asarray(list(values), dtype=np.float64)
    return float(array.var()) if array.size >= 2 else float("nan")


def window_variance(source: str, signal: Iterable[float]) -> float:
    """
    ``V`` of a window in the signal's units: eq. 21 for ``"reward"`` and ``"critic_loss"``; for
    ``"return"``, whose values are already variances (the batch mean of sigma^2 of each update), their mean.
    """
    return float(np.mean(list(signal))) if source == "return" else population_variance(signal)


def window_second_moment(source: str, signal: Iterable[float], return_means: Iterable[float] = ()) -> float:
    """
    The divisor of ``variance_scale="mean_square"``: the window's mean square; for ``"return"``, the
    predicted second moment ``mean(sigma^2) + mean(mu)^2`` (``return_means``: the critic's mean return
    of the same updates).
    """
    if source == "return":
        means = list(return_means)
        return window_variance(source, signal) + (float(np.mean(means)) ** 2 if means else 0.0)
    return float(np.mean(np.square(list(signal))))


@dataclass(eq=False)
class ControllerState(Mapping[str, Any]):
    """
    What a controller carries from epoch to epoch and through save/load (the model's
    ``alpha_controller_state``).

    It also reads as the plain dict that files keep (``state["epoch"]``, ``dict(state)``), and it
    pickles as that dict, so that a saved model needs no class of this package to be read;
    :meth:`from_saved` takes such a dict back (files of 0.1.0 lack some keys: they take their fresh values).
    """

    #: The controller class that wrote it: a controller of another kind starts afresh
    kind: str
    #: Adjustments made so far
    epoch: int = 0
    #: alpha after the last adjustment (None until the controller starts)
    alpha: float | None = None
    #: alpha when the controller started (eq. 18's alpha_0)
    alpha0: float | None = None
    #: ``V`` of the last adjustment, scaled
    variance: float = float("nan")
    #: The divisor of ``V``: the reference epoch's (``variance_scale="relative"``) or the largest so far
    #: (``"peak"``); None until measured
    reference: float | None = None
    #: The last ``window`` values of the signal
    signal: deque[float] = field(default_factory=deque)
    #: The critic's mean return of the same updates (``"return"`` with ``variance_scale="mean_square"``)
    return_mean: deque[float] = field(default_factory=deque)
    #: Env step at which the current epoch started
    epoch_start: int = 0
    #: Episodes ended in the current epoch (``epoch_length="episode"``)
    episodes: int = 0
    #: The model's update count when the signal last read its statistics
    n_updates_seen: int = 0
    #: Epochs whose ``V`` was inside the band
    epochs_in_band: int = 0
    #: Consecutive epochs in which the rule pushed alpha against a clamp
    epochs_at_clamp: int = 0
    #: Whether this run warned about it
    clamp_warned: bool = False
    #: The arguments of the controller that drives it (:attr:`AlphaController.config`)
    config: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def fresh(cls, kind: str, window: int) -> "ControllerState":
        return cls(kind=kind, signal=deque(maxlen=window), return_mean=deque(maxlen=window))

    @classmethod
    def from_saved(cls, saved: Mapping[str, Any], window: int) -> "ControllerState":
        """A saved state (a dict, as files keep it, or a state), its windows resized to ``window``."""
        state = cls.fresh(saved["kind"], window)
        for name in _STATE_FIELDS:
            if name in saved and name not in ("signal", "return_mean"):
                setattr(state, name, saved[name])
        state.signal.extend(saved.get("signal", ()))
        state.return_mean.extend(saved.get("return_mean", ()))
        return state

    def as_dict(self) -> dict[str, Any]:
        """The plain dict of the state, as files keep it (the windows are the state's own deques)."""
        return {name: getattr(self, name) for name in _STATE_FIELDS}

    def __getitem__(self, name: str) -> Any:
        if name not in _STATE_FIELDS:
            raise KeyError(name)
        return getattr(self, name)

    def __iter__(self) -> Iterator[str]:
        return iter(_STATE_FIELDS)

    def __len__(self) -> int:
        return len(_STATE_FIELDS)

    def __reduce__(self) -> tuple[Any, ...]:
        return dict, (self.as_dict(),)


_STATE_FIELDS = tuple(f.name for f in fields(ControllerState))


def init_params(cls: type) -> tuple[str, ...]:
    """The named arguments of ``cls.__init__`` (not ``self``, ``verbose``, ``*args`` or ``**kwargs``)."""
    parameters = inspect.signature(cls.__init__).parameters.values()  # type: ignore[misc]
    variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return tuple(p.name for p in parameters if p.name not in ("self", "verbose") and p.kind not in variadic)


class AlphaController(BaseCallback, ABC):
    """
    Base of the alpha controllers: the epoch cadence, the signal window, the scale of ``V``,
    clamping, logging and state.

    :param variance_source: The signal of ``V``: ``"return"`` (the critic's predicted return
        variance; needs a distributional critic), ``"reward"`` (per-step rewards, times the model's
        ``reward_scale``) or ``"critic_loss"`` (the critic loss of each update)
    :param variance_scale: How ``V`` is made comparable with the band: ``"relative"``: divided by its
        own value at the first epoch after learning starts (that epoch only measures it); ``"peak"``:
        divided by its largest value so far, this epoch's included (so ``V <= 1``: the band reads
        "the signal's variance has fallen to 5-50 % of its peak"; no epoch is spent measuring);
        ``"mean_square"``: divided by the signal's second moment over the same window, so that it lies
        in [0, 1] (``Var X / mean(X^2)``; for ``"return"``, ``mean(sigma^2) / (mean(sigma^2) + mean(mu)^2)``,
        the predicted return variance over the predicted second moment); ``"absolute"``: ``V`` in the
        signal's units, as the paper prints it
    :param window: ``n`` of eq. 21: how many recent values of the signal ``V`` is computed over
    :param epoch_length: An epoch is this many env steps (int; on average, when rollouts of several
        steps do not end on its boundaries), or ``"episode"``: each episode's end, in any of the envs.
        Alpha is adjusted at the end of a rollout, once per epoch that ended in it.
    :param initial_alpha: alpha at the start of training; None: the model's current alpha.
        A model that carries the state of a controller of the same kind (and, for the rules that
        read ``V``, the same ``variance_source`` and ``variance_scale``) resumes instead.
    :param alpha_min: Lower clamp of alpha
    :param alpha_max: Upper clamp of alpha
    :param v_low: Lower bound of the target variance band
    :param v_high: Upper bound of the target variance band
    :param adjust_during_warmup: Also adjust alpha before ``learning_starts`` (while the model only
        collects random actions); off by default: epochs start with learning
    :param clamp_warning_epochs: Warn once when the rule has pushed alpha against ``alpha_min`` or
        ``alpha_max`` for this many consecutive epochs (a rule that leaves alpha where it sits, inside
        the band, does not count; ``adapt/at_clamp`` logs every epoch whether alpha sits at a clamp)
    :param verbose: 1 prints each adjustment

    For ``"return"``, each value of the signal is already a variance (the batch mean of the
    predicted sigma^2 of one update), so ``V`` is its mean over the window; for ``"reward"`` and
    ``"critic_loss"``, ``V`` is eq. 21 over the window.
    """

    #: Names of the rule's own arguments (for :attr:`config`): those of its ``__init__``
    rule_params: ClassVar[tuple[str, ...]] = ()
    #: Whether the rule reads ``V`` (the decays do not: they need no reference epoch)
    uses_variance: ClassVar[bool] = True
    #: Declares a callback that sets alpha: DSAC refuses two in one run
    drives_alpha: ClassVar[bool] = True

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
        variance_scale: str = "relative",
        adjust_during_warmup: bool = False,
        clamp_warning_epochs: int = 10,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if variance_source not in VARIANCE_SOURCES:
            raise ValueError(f"variance_source must be one of {VARIANCE_SOURCES}, got {variance_source!r}")
        if variance_scale not in VARIANCE_SCALES:
            raise ValueError(f"variance_scale must be one of {VARIANCE_SCALES}, got {variance_scale!r}")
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
            if not alpha_min <= initial_alpha <= alpha_max:
                raise ValueError(
                    f"initial_alpha must be in [alpha_min, alpha_max] = [{alpha_min!r}, {alpha_max!r}], got {initial_alpha!r}"
                )
        if not (is_finite_number(v_low) and is_finite_number(v_high)) or v_low >= v_high:
            raise ValueError(f"v_low must be < v_high (both finite), got v_low={v_low!r}, v_high={v_high!r}")
        if v_low < 0:
            raise ValueError(f"v_low must be >= 0 (V is a variance), got {v_low!r}")
        if variance_scale in ("peak", "mean_square") and v_low >= 1:
            raise ValueError(f"v_low must be < 1 with variance_scale={variance_scale!r} (V <= 1 there), got {v_low!r}")
        if not isinstance(adjust_during_warmup, bool):
            raise ValueError(f"adjust_during_warmup must be True or False, got {adjust_during_warmup!r}")
        if not is_positive_int(clamp_warning_epochs):
            raise ValueError(f"clamp_warning_epochs must be an integer >= 1, got {clamp_warning_epochs!r}")
        self.variance_source = variance_source
        self.variance_scale = variance_scale
        self.window = window
        self.epoch_length = epoch_length
        self.initial_alpha = initial_alpha
        self.alpha_min = alpha_min
        self.alpha_max = alpha_max
        self.v_low = v_low
        self.v_high = v_high
        self.adjust_during_warmup = adjust_during_warmup
        self.clamp_warning_epochs = clamp_warning_epochs
        self.state = ControllerState.fresh(type(self).__name__, window)
        self.target: AlphaTarget

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.rule_params = tuple(name for name in init_params(cls) if name not in BASE_PARAMS)

    # --- The rule of each controller ----------------------------------------------------------

    @abstractmethod
    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
        """
        The unclamped alpha after epoch ``epoch`` (1 for the first adjustment); a pure function of
        its arguments and the controller's settings.

        :param alpha: alpha before this epoch
        :param variance: ``V`` of this epoch, scaled (``variance_scale``)
        :param epoch: 1-based index of this epoch
        :param alpha0: alpha when the controller started
        """

    def clamp(self, alpha: float) -> float:
        return float(np.clip(alpha, self.alpha_min, self.alpha_max))

    def step(self, alpha: float, variance: float, epoch: int) -> float:
        """
        One epoch of the rule, clamped to ``[alpha_min, alpha_max]``. Used on its own, the rule
        takes the first alpha it steps from as alpha_0 (kept in :attr:`state`).
        """
        if self.state.alpha0 is None:
            self.state.alpha0 = alpha
        return self.clamp(self.next_alpha(alpha, variance, epoch, self.state.alpha0))

    def in_band(self, variance: float) -> bool:
        return self.v_low <= variance <= self.v_high

    def at_clamp(self, alpha: float) -> bool:
        return alpha <= self.alpha_min * (1 + 1e-9) or alpha >= self.alpha_max * (1 - 1e-9)

    def pushed_against_clamp(self, alpha: float, unclamped: float) -> str | None:
        """
        ``"alpha_min"`` or ``"alpha_max"`` when the rule moved alpha (from ``alpha`` to ``unclamped``)
        to or past that clamp, else None: leaving alpha where it sits is no push.
        """
        if unclamped < alpha and unclamped <= self.alpha_min * (1 + 1e-9):
            return "alpha_min"
        if unclamped > alpha and unclamped >= self.alpha_max * (1 - 1e-9):
            return "alpha_max"
        return None

    @property
    def config(self) -> dict[str, Any]:
        """The arguments of this controller; saved in its state, so a run records what drove it."""
        return {name: getattr(self, name) for name in (*BASE_PARAMS, *self.rule_params)}

    # --- Callback plumbing ------------------------------------------------------------------------

    def _init_callback(self) -> None:
        self.target = alpha_target(self.model)
        # A decay never reads V: on a model without the signal (SAC / TQC: no "return") it runs and logs V as nan
        self.collects = self.target.has_signal(self.variance_source)
        if not self.collects and self.uses_variance:
            self.target.update_signal(self.variance_source, 0)  # raises, naming the sources the model has
        saved = self.target.controller_state
        if isinstance(saved, Mapping) and saved.get("kind") == type(self).__name__ and self._reads_as(saved):
            # Resume: alpha, epoch, counters, reference and signal window continue (alpha is the state's: on
            # SAC / TQC with ent_coef="auto" the model's moved with the dual steps of the last train())
            self.state = ControllerState.from_saved(saved, self.window)
            alpha = self.state.alpha if self.state.alpha is not None else self.target.alpha
        else:
            self.state = ControllerState.fresh(type(self).__name__, self.window)
            alpha = self.initial_alpha if self.initial_alpha is not None else self.target.alpha
            self.state.epoch_start = self.model.num_timesteps
            self.state.n_updates_seen = self.target.n_updates
        self.state.config = self.config
        # A run that restarted its step counter (reset_num_timesteps=True) starts a new epoch now
        self.state.epoch_start = min(self.state.epoch_start, self.model.num_timesteps)
        self.state.n_updates_seen = min(self.state.n_updates_seen, self.target.n_updates)
        self.state.alpha = self.clamp(alpha)
        if self.state.alpha0 is None:
            self.state.alpha0 = self.state.alpha
        self.target.set_alpha(self.state.alpha)
        self.target.controller_state = self.state

    def _reads_as(self, saved: Mapping[str, Any]) -> bool:
        """
        Whether a saved state of this kind measured ``V`` as this controller does (the same
        ``variance_source`` and ``variance_scale``, where the state records them): if not, its signal
        window and reference mean something else, and this controller starts afresh, with a warning.
        """
        config = saved.get("config") or {}
        differs = {
            name: config[name]
            for name in ("variance_source", "variance_scale")
            if self.uses_variance and name in config and config[name] != getattr(self, name)
        }
        if differs:
            mine = {name: getattr(self, name) for name in differs}
            warnings.warn(
                f"the model's {type(self).__name__} state was saved with {differs}, this controller has {mine}: "
                "its signal window and reference of V do not apply, so it starts afresh",
                stacklevel=2,
            )
        return not differs

    def _on_rollout_start(self) -> None:
        # Collect right after train(), not before the next one: SB3 SAC / TQC keep only its last critic
        # loss, in the logger, which a dump inside the coming rollout (an episode's end at log_interval) clears
        self._collect_updates()

    def _on_step(self) -> bool:
        if self.variance_source == "reward":
            scale = self.target.reward_scale
            self.state.signal.extend((scale * np.asarray(self.locals["rewards"], dtype=np.float64)).ravel().tolist())
        if self.epoch_length == "episode":
            self.state.episodes += int(np.sum(self.locals["dones"]))
        return True

    def _on_rollout_end(self) -> None:
        # Right before train() (the updates since the last one were collected at this rollout's start): end
        # the epoch if one is due (epochs start with learning)
        if self._in_warmup():
            self.state.epoch_start, self.state.episodes = self.model.num_timesteps, 0  # the clock restarts
        elif due := self._epochs_due():
            if len(self.state.signal) >= 2 or not self.uses_variance:
                self._end_epochs(due)
            else:  # a rule that reads V has no update to measure it on yet (adjust_during_warmup): the epochs pass
                self._move_clock(due)
        # Set alpha before every train(), an epoch's or not: SAC / TQC may run their own dual step
        self.target.set_alpha(self.state.alpha)

    def _collect_updates(self) -> None:
        """Append the statistics of the updates made since the last call (``"reward"`` collects in ``_on_step``)."""
        n_new = self.target.n_updates - self.state.n_updates_seen
        if self.variance_source == "reward" or n_new <= 0 or not self.collects:
            return
        self.state.n_updates_seen = self.target.n_updates
        self.state.signal.extend(self.target.update_signal(self.variance_source, n_new))
        if self.variance_source == "return" and self.variance_scale == "mean_square":
            self.state.return_mean.extend(self.target.update_signal("return_mean", n_new))

    def _in_warmup(self) -> bool:
        """Before the first ``train()``: this rollout end is the last one that only collects."""
        return not self.adjust_during_warmup and self.model.num_timesteps <= self.target.learning_starts

    def _epochs_due(self) -> int:
        """
        The epochs ended since the last adjustment: the episodes ended, every env's (``"episode"``), or
        the whole ``epoch_length`` spans of env steps since ``epoch_start``. A rollout of several steps
        (``n_envs > 1``, ``train_freq > 1``) can end more than one.
        """
        if self.epoch_length == "episode":
            return self.state.episodes
        return (self.model.num_timesteps - self.state.epoch_start) // self.epoch_length  # type: ignore[operator]

    def _end_epochs(self, n_epochs: int) -> None:
        """
        Measure ``V`` of the window once; step alpha by the rule once per epoch ended, or measure the
        reference of ``V`` (the first rollout end that ends epochs, which leaves alpha as it is). The clock
        moves on by whole epochs, so that epochs keep ``epoch_length`` env steps on average when a rollout
        does not end on an epoch's boundary.
        """
        raw = window_variance(self.variance_source, self.state.signal) if self.state.signal else math.nan
        self._move_clock(n_epochs)
        if self.uses_variance and self.variance_scale in ("relative", "peak"):
            if self.variance_scale == "relative" and self.state.reference is None:
                # The reference epoch: measure V_0, leave alpha as it is. The epochs that ended with it have
                # no V of their own (V / V_0 = 1 by construction): they leave it too
                self.state.reference = max(raw, 1e-12)
                self.logger.record("adapt/variance_reference", self.state.reference)
                return
            if self.variance_scale == "peak":
                self.state.reference = max(raw, self.state.reference or 1e-12)
                self.logger.record("adapt/variance_reference", self.state.reference)
        variance = self.scaled(raw)  # one V for every epoch this rollout ended
        for _ in range(n_epochs):
            self._adjust(raw, variance)

    def _move_clock(self, n_epochs: int) -> None:
        """Start the next epoch: ``n_epochs`` whole epochs after the last one's start, or count episodes afresh."""
        if self.epoch_length == "episode":
            self.state.episodes = 0
        else:
            self.state.epoch_start += n_epochs * self.epoch_length  # type: ignore[operator]

    def scaled(self, raw: float) -> float:
        """``V`` (``raw``, in the signal's units) on the scale of ``variance_scale`` (relative, peak: reference set)."""
        if not self.uses_variance or self.variance_scale == "absolute":
            return raw
        if self.variance_scale in ("relative", "peak"):
            return raw / self.state.reference  # type: ignore[operator]
        second_moment = window_second_moment(self.variance_source, self.state.signal, self.state.return_mean)
        return raw / max(second_moment, 1e-12)

    def _adjust(self, raw: float, variance: float) -> None:
        """One adjustment of alpha by the rule, counted and logged."""
        epoch, previous = self.state.epoch + 1, self.state.alpha
        assert previous is not None and self.state.alpha0 is not None  # set when the run started
        unclamped = self.next_alpha(previous, variance, epoch, self.state.alpha0)
        alpha = self.clamp(unclamped)
        self.state.alpha, self.state.variance, self.state.epoch = alpha, variance, epoch
        self.state.epochs_in_band += int(self.in_band(variance))
        self._count_clamp_pushes(self.pushed_against_clamp(previous, unclamped), alpha, variance)
        for key, value in {
            "alpha": alpha,
            "variance": variance,
            "variance_raw": raw,
            "in_band": float(self.in_band(variance)),
            "in_band_fraction": self.state.epochs_in_band / epoch,
            "at_clamp": float(self.at_clamp(alpha)),
            "epoch": epoch,
        }.items():
            self.logger.record(f"adapt/{key}", value)
        if self.verbose >= 1:
            print(f"{type(self).__name__} epoch {epoch}: V={variance:.4g} alpha={alpha:.4g}")

    def _count_clamp_pushes(self, bound: str | None, alpha: float, variance: float) -> None:
        """Count the consecutive epochs in which the rule pushed alpha against a clamp; warn once per run."""
        self.state.epochs_at_clamp = self.state.epochs_at_clamp + 1 if bound is not None else 0
        if bound is None or self.state.epochs_at_clamp < self.clamp_warning_epochs or self.state.clamp_warned:
            return
        self.state.clamp_warned = True
        warnings.warn(
            f"{type(self).__name__}: alpha has been at {bound}={alpha:g} for {self.state.epochs_at_clamp} epochs, the rule "
            f"pushing it there (V={variance:.3g}, band [{self.v_low:g}, {self.v_high:g}]): the controller is not adapting; "
            "check the scale of V (variance_scale, the controllers guide's table of V) or the band",
            stacklevel=2,
        )

    def _on_training_end(self) -> None:
        # rl-zoo3 calls this twice (and on callbacks a run never started): re-asserting alpha
        # and the state is idempotent
        if getattr(self, "model", None) is None:
            return
        self.target.set_alpha(self.state.alpha)  # type: ignore[arg-type]
        self.target.controller_state = self.state


#: Arguments every controller has (those of :class:`AlphaController`); :attr:`AlphaController.rule_params` adds the rule's own
BASE_PARAMS = init_params(AlphaController)


def _safe_exp(exponent: float) -> float:
    """``exp`` that saturates instead of overflowing; the clamp to alpha_max follows anyway."""
    return math.exp(min(exponent, 700.0))


class LinearDecayAlpha(AlphaController):
    """
    Linear decay (eq. 17): ``alpha <- alpha - gamma_decay`` each epoch, whatever ``V``.

    :param gamma_decay: Decrement per epoch (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    uses_variance = False

    def __init__(self, gamma_decay: float = 1e-3, **kwargs: Any):
        check_non_negative("gamma_decay", gamma_decay)
        self.gamma_decay = gamma_decay
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
        return alpha - self.gamma_decay


class ExponentialDecayAlpha(AlphaController):
    """
    Exponential decay (eq. 18), whatever ``V``, at epoch ``i = 1, 2, ...``:

    - ``form="plain"`` (default): ``alpha_i = alpha_0 exp(-decay_rate * i)``, the decay the paper's
      prose describes (sec. 2.2, "alpha_0 exp(-k t)");
    - ``form="compounding"``: ``alpha <- alpha * exp(-decay_rate * i)`` each epoch, eq. 18 as printed,
      i.e. ``alpha_0 exp(-decay_rate * i (i + 1) / 2)``.

    :param decay_rate: lambda (>= 0)
    :param form: ``"plain"`` or ``"compounding"``
    :param kwargs: See :class:`AlphaController`
    """

    uses_variance = False
    FORMS = ("plain", "compounding")

    def __init__(self, decay_rate: float = 1e-3, form: str = "plain", **kwargs: Any):
        check_non_negative("decay_rate", decay_rate)
        if form not in self.FORMS:
            raise ValueError(f"form must be one of {self.FORMS}, got {form!r}")
        self.decay_rate = decay_rate
        self.form = form
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
        if self.form == "compounding":
            return alpha * _safe_exp(-self.decay_rate * epoch)
        return alpha0 * _safe_exp(-self.decay_rate * epoch)


class LinearAdaptiveAlpha(AlphaController):
    """
    Linear variance-adaptive rule (eq. 19): ``V < V_low: alpha += beta (V_low - V)``;
    ``V > V_high: alpha -= beta (V - V_high)``; unchanged inside the band.

    :param beta: Gain (>= 0)
    :param kwargs: See :class:`AlphaController`
    """

    def __init__(self, beta: float = 0.01, **kwargs: Any):
        check_non_negative("beta", beta)
        self.beta = beta
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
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

    def __init__(self, beta: float = 0.1, **kwargs: Any):
        check_non_negative("beta", beta)
        self.beta = beta
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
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

    def __init__(self, beta_decay: float = 0.99, beta_inc: float = 1.01, **kwargs: Any):
        if not is_finite_number(beta_decay) or not 0.0 < beta_decay <= 1.0:
            raise ValueError(f"beta_decay must be in (0, 1], got {beta_decay!r}")
        if not is_finite_number(beta_inc) or beta_inc < 1.0:
            raise ValueError(f"beta_inc must be >= 1, got {beta_inc!r}")
        self.beta_decay = beta_decay
        self.beta_inc = beta_inc
        super().__init__(**kwargs)

    def next_alpha(self, alpha: float, variance: float, epoch: int, alpha0: float) -> float:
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
    cls = CONTROLLERS[spec["kind"]]
    allowed = (*cls.rule_params, *BASE_PARAMS, "verbose")
    if unknown := sorted(set(kwargs) - set(allowed)):
        raise ValueError(f"alpha_controller={spec!r}: unknown argument(s) {unknown} of {spec['kind']}, allowed: {allowed}")
    return cls(**kwargs)
