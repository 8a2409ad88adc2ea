"""Distributional Soft Actor-Critic (DSAC-T) for Stable-Baselines3."""

import contextlib
import inspect
import io
import json
import pathlib
import warnings
import zipfile
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.save_util import json_to_data, open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples
from stable_baselines3.common.utils import get_parameters_by_name, update_learning_rate

from sb3_dsac.callbacks import AlphaController, make_alpha_controller
from sb3_dsac.common import torch_private
from sb3_dsac.common.buffers import DSACReplayBuffer
from sb3_dsac.common.checks import is_finite_number, is_non_negative_int, is_positive_int, is_positive_number
from sb3_dsac.common.critic_types import CRITIC_TYPES, check_critic_type
from sb3_dsac.common.distribution import ReturnDistribution, SoftTDTarget, update_running_std
from sb3_dsac.common.entropy import ENTROPY_UNITS, EntropyCoefficient, initial_ent_coef, log_prob_shift
from sb3_dsac.common.gaussian import DEFAULT_CRITIC_LOSS, LEGACY_CRITIC_LOSS
from sb3_dsac.common.optim import optimizer_step, zero_grad
from sb3_dsac.common.risk import RiskMeasure
from sb3_dsac.dsac.policies import (
    DEFAULT_ACTIVATION_FN,
    DEFAULT_NET_ARCH,
    DSAC_T_ACTIVATION_FN,
    DSAC_T_NET_ARCH,
    CnnPolicy,
    DSACActor,
    DSACPolicy,
    MlpPolicy,
    MultiInputPolicy,
)

SelfDSAC = TypeVar("SelfDSAC", bound="DSAC")

#: ``matmul_precision`` values: torch's ``set_float32_matmul_precision`` levels, or None (untouched)
MATMUL_PRECISIONS = (None, "highest", "high", "medium")
#: ``update_order`` values: SB3 SAC's (critic step, then the actor loss on the stepped critics) or DSAC-T's
UPDATE_ORDERS = ("sb3", "reference")
#: Names ``target_entropy`` takes besides a float (see :meth:`DSAC._resolve_target_entropy`)
TARGET_ENTROPIES = ("auto", "reference")
#: The action spaces DSAC acts in (SB3's ``supported_action_spaces``)
SUPPORTED_ACTION_SPACES = (spaces.Box,)
#: DSAC's policy classes by their SB3 names
POLICY_ALIASES: dict[str, type[DSACPolicy]] = {
    "MlpPolicy": MlpPolicy,
    "CnnPolicy": CnnPolicy,
    "MultiInputPolicy": MultiInputPolicy,
}


@contextlib.contextmanager
def float32_matmul_precision(precision: str | None) -> Iterator[None]:
    """Run the block with torch's float32 matmul precision at ``precision`` (None: as it is), then restore it."""
    if precision is None:
        yield
        return
    previous = th.get_float32_matmul_precision()
    th.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        th.set_float32_matmul_precision(previous)


def saved_settings(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any]:
    """
    The plain (JSON) entries of a saved model's ``data`` and its ``policy_class`` and ``policy_kwargs``, deserialized
    as SB3's ``load`` does, read without loading the model; ``{}`` where the file cannot be read that way (SB3's
    ``load`` then says why; an entry that does not deserialize is left out, and ``load`` warns of it). A file object
    is left where it was.
    """
    try:
        file = open_path(path, "r", suffix="zip")
    except (OSError, TypeError, ValueError):
        return {}
    position = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return {}
    finally:
        if isinstance(path, str | pathlib.Path):
            file.close()
        else:
            file.seek(position)
    settings = {name: value for name, value in data.items() if not isinstance(value, dict | list)}
    policy = {name: data[name] for name in ("policy_class", "policy_kwargs") if name in data}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {**settings, **json_to_data(json.dumps(policy))}


def naming_nets(policy_kwargs: dict[str, Any], net_arch: Iterable[int], activation_fn: type[th.nn.Module]) -> dict[str, Any]:
    """``policy_kwargs`` with ``net_arch`` and ``activation_fn`` where they leave them out (or give None)."""
    nets = {"net_arch": list(net_arch), "activation_fn": activation_fn}
    return {**policy_kwargs, **{name: value for name, value in nets.items() if policy_kwargs.get(name) is None}}


def file_defaults(saved: dict[str, Any]) -> dict[str, Any]:
    """
    What a saved file (:func:`saved_settings`) left to the defaults of the version that saved it, where they have
    changed since: the Gaussian critic of a file that names no loss (0.1.0's) trained with ``"dsac-t"``; a quantile
    critic's file naming ``"dsac-t"`` (the default when it was saved, and no option of that critic) takes today's;
    a policy of :data:`POLICY_ALIASES` whose ``policy_kwargs`` leave out ``net_arch`` or ``activation_fn`` (saved
    before 0.2.0 took SAC's nets: DSAC names both since) was built with DSAC-T's.
    """
    if not saved:
        return {}
    pinned: dict[str, Any] = {}
    critic_type = saved.get("critic_type", "gaussian")
    if critic_type == "gaussian" and "critic_loss" not in saved:
        pinned["critic_loss"] = LEGACY_CRITIC_LOSS
    if critic_type != "gaussian" and saved.get("critic_loss") == LEGACY_CRITIC_LOSS:
        pinned["critic_loss"] = DEFAULT_CRITIC_LOSS
    policy_kwargs = saved.get("policy_kwargs")
    if saved.get("policy_class") in POLICY_ALIASES.values() and isinstance(policy_kwargs, dict):
        named = naming_nets(policy_kwargs, DSAC_T_NET_ARCH, DSAC_T_ACTIVATION_FN)
        if named != policy_kwargs:
            pinned["policy_kwargs"] = named
    return pinned


class UpdateStatistics:
    """
    Bounded history of per-gradient-step training statistics, for callbacks.

    :param maxlen: How many gradient steps are kept
    """

    def __init__(self, maxlen: int = 10_000) -> None:
        #: Batch mean of the predicted return variance (sigma^2, or the variance across the quantiles;
        #: mean over the critics), one per update
        self.return_variance: deque[float] = deque(maxlen=maxlen)
        #: Critic loss, one per update
        self.critic_loss: deque[float] = deque(maxlen=maxlen)
        #: Batch mean of the predicted return mean (mean over the critics), one per update
        self.q_mean: deque[float] = deque(maxlen=maxlen)

    def extend_from(self, other: "UpdateStatistics") -> None:
        """Append another history's values (a resized window keeps the newest)."""
        for name in ("return_variance", "critic_loss", "q_mean"):
            getattr(self, name).extend(getattr(other, name, ()))


class DSAC(OffPolicyAlgorithm):
    """
    Distributional Soft Actor-Critic, with a Gaussian (DSAC-T) or a quantile (DSAC of Ma et al.) critic.

    ``critic_type="gaussian"``: DSAC-T, Duan et al. 2023, https://arxiv.org/abs/2310.05858 ; twin
    Gaussian critics, expected-value substitution for the mean target, a clipped sampled target
    for the variance, variance-based loss weighting, and (``policy_delay=2``) delayed actor updates.
    ``critic_type="quantile"``: Ma et al. 2020, https://arxiv.org/abs/2004.14547 ; twin quantile
    critics trained with the quantile Huber loss against per-quantile twin-minimum targets (or
    TQC's truncation), and risk-sensitive actor objectives. Both names are "DSAC". The variance-adaptive
    entropy controllers of "Distributional Soft Actor-Critic with Adaptive Entropy Regularization"
    drive alpha through :attr:`temperature` and read :attr:`update_stats`.

    Defaults: SB3 SAC's networks (2 x 256 ReLU; DSAC-T's 3 x 256 GELU with ``policy_kwargs=dict(net_arch=[256] * 3,
    activation_fn=nn.GELU)``), the DSAC-T reference's July-2025 critic loss, ``tau=0.005``,
    ``gamma=0.99``, ``batch_size=256``, ``buffer_size=1e6``, target entropy ``-dim(A)``, and SB3 SAC's update schedule
    at one gradient step per env step: ``learning_rate=3e-4``, alpha learned at the same rate, actor,
    alpha and target critics every step (``policy_delay=1``; DSAC-T's delayed update is
    ``policy_delay=2``), so that at equal env steps DSAC compares with SAC and TQC as users run them;
    the reference's schedule (lr 1e-4, alpha lr 3e-4, delay 2) learns later there. The documentation's
    DSAC page ("Comments") lists every default with its source, and its results pages the measurements.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: Adam learning rate of actor and critics, or a schedule of the remaining progress
    :param buffer_size: Size of the replay buffer
    :param learning_starts: How many steps to collect before learning starts
    :param batch_size: Minibatch size of each gradient step
    :param tau: Soft update coefficient of the target critics
    :param gamma: Discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or ``(n, "episode")``
    :param gradient_steps: Gradient steps after each rollout (-1: as many as env steps collected)
    :param action_noise: Optional action noise for exploration
    :param replay_buffer_class: Replay buffer class (for instance ``HerReplayBuffer``); None takes
        :class:`~sb3_dsac.common.buffers.DSACReplayBuffer` for ``Box`` observations with ``n_steps=1``
        (SB3's, storing float64 observations as float32), and SB3's choice otherwise
    :param replay_buffer_kwargs: Keyword arguments of the replay buffer
    :param optimize_memory_usage: Memory efficient replay buffer variant
    :param n_steps: n-step returns (``NStepReplayBuffer``); its per-transition discounts are honoured
    :param ent_coef: Entropy coefficient alpha: a float (fixed), ``"auto"`` (learned, starting at 1)
        or ``"auto_<x>"`` (learned, starting at x)
    :param ent_coef_learning_rate: Adam learning rate of the learned entropy coefficient, constant; None:
        ``learning_rate`` and its schedule, as SB3 SAC
    :param target_entropy: Target entropy of the learned coefficient: ``"auto"`` = ``-dim(A)`` in SB3's
        squashed [-1, 1] action units (SB3 SAC), ``"reference"`` = ``-dim(A)`` in the environment's
        action units (the DSAC-T reference), or a float in the units of ``entropy_units``. In squashed
        units ``"reference"`` is ``-dim(A) - sum log((high - low) / 2)``; in env units ``"auto"`` is
        ``-dim(A) + sum log((high - low) / 2)``: either name asks for the same policy entropy in both units
    :param entropy_units: Where ``log pi`` is measured, in the soft TD target, the actor loss and the dual
        step alike: ``"squashed"`` (SB3 SAC's tanh-squashed actions in [-1, 1]) or ``"env"`` (the
        environment's actions, as the DSAC-T reference), where the per-step entropy bonus
        ``-alpha log pi`` is ``alpha * sum log((high - low) / 2)`` apart (15.6 alpha lower on Humanoid's +-0.4 bounds)
    :param policy_delay: The critics step every gradient step; the actor, alpha and the target
        critics every ``policy_delay`` gradient steps
    :param reward_scale: Rewards are multiplied by this inside the update (the buffer keeps raw rewards)
    :param critic_type: ``"gaussian"`` (DSAC-T) or ``"quantile"`` (Ma et al. 2020)
    :param n_quantiles: Quantiles per critic (quantile critic); None: ``policy_kwargs["n_quantiles"]``
        (TQC's spelling) or 25
    :param top_quantiles_to_drop: Quantile critic only: None takes the per-quantile twin minimum in
        the target; an integer k pools the critics' quantiles and drops the top k per critic (TQC)
    :param risk: Actor objective: ``"neutral"``, ``"cvar_<eta>"``, ``"wang_<eta>"`` or ``"mean_std_<lambda>"``
        (see :mod:`sb3_dsac.common.risk`); every measure has a closed form for the Gaussian critic
    :param clip_bound: Clipping boundary b of the sampled target: ``"adaptive"`` (``b_i = 3 sigma_bar_i``,
        DSAC-T) or a positive float (fixed, the older DSAC's ``b = 10``)
    :param tau_b: Smoothing coefficient of the running mean ``sigma_bar`` of each critic's std; None:
        ``tau``, as the DSAC-T reference (``tau_b = kwargs.get("tau_b", tau)``); so with ``tau=0``
        ``sigma_bar`` keeps the first batch's mean std unless ``tau_b`` is given
    :param critic_loss: Gaussian critic: ``"dsac-t-2025"`` (the reference's July-2025 revision, see
        :func:`~sb3_dsac.common.gaussian.gaussian_critic_loss_2025`; the default) or ``"dsac-t"`` (the DSAC-T
        paper's loss, the default before it; a saved model loads with the loss it trained with)
    :param alpha_controller: Optional ``dict(kind=..., **kwargs)`` of a :mod:`sb3_dsac.callbacks`
        controller (kinds: ``linear_decay``, ``exponential_decay``, ``linear_adaptive``,
        ``exponential_adaptive``, ``multiplicative``) that :meth:`learn` attaches to every run, for
        example ``dict(kind="exponential_adaptive", beta=0.5, v_low=0.05, v_high=0.5)``. As a
        constructor argument it is saved with the model and reachable by rl-zoo3's Optuna sampler.
        A second controller passed to :meth:`learn` is refused (rl-zoo3's YAML callback merges into
        it: :class:`sb3_dsac.zoo.ZooDSAC`).
    :param update_stats_window: How many gradient steps :attr:`update_stats` keeps
    :param matmul_precision: Opt-in reduced precision of the float32 matrix products of the update:
        ``"high"`` or ``"medium"`` (torch's ``set_float32_matmul_precision``; on CPUs with bfloat16
        units, ``"medium"`` runs them in bfloat16), set for each :meth:`train` call and restored
        after it, so rollouts, evaluation and the rest of the process keep theirs. None (default):
        torch's setting, untouched. It changes the numerics: see the documentation's "Speed" guide
    :param update_order: ``"sb3"`` (default, SB3 SAC's): the critics step, then the actor loss reads
        the stepped critics. ``"reference"`` (DSAC-T's ``dsac_v2.py``): on the updates where the actor
        steps, both losses read the critics before their step, which lets them share the first
        critic layer's product with the observations (fewer matrix products per update), then both
        step. The two orders give different numbers: see the documentation's "Speed" guide.
        With ``policy_delay=k`` the actor steps at the updates ``k, 2k, ...`` in SB3's order (counting
        from 1, as ``_n_updates``) and at ``1, k + 1, 2k + 1, ...`` in the reference's, whose update
        counter starts at 0 (``iteration % delay_update == 0``)
    :param check_inputs: Refuse (``ValueError``) observations (an episode's last one too) and rewards
        with NaN or inf from the environment. Non-finite losses always stop training with a
        ``FloatingPointError`` that names the quantity and the gradient step.
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new gSDE noise matrix every n steps (-1: once per rollout)
    :param use_sde_at_warmup: Whether to use gSDE instead of uniform sampling during warm up
    :param stats_window_size: Episodes averaged in the rollout logs
    :param tensorboard_log: Tensorboard log folder (None: no tensorboard)
    :param policy_kwargs: Extra arguments of the policy (see :class:`~sb3_dsac.dsac.policies.DSACPolicy`)
    :param verbose: 0 no output, 1 info, 2 debug
    :param seed: Seed of the pseudo random generators
    :param device: Device (cpu, cuda, ...), ``"auto"`` uses a GPU when there is one
    :param _init_setup_model: Whether to build the networks at creation
    :param top_quantiles_to_drop_per_net: TQC's spelling of ``top_quantiles_to_drop``
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = dict(POLICY_ALIASES)
    policy: DSACPolicy
    actor: DSACActor

    def __init__(
        self,
        policy: str | type[DSACPolicy],
        env: GymEnv | str,
        learning_rate: float | Callable[[float], float] = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        ent_coef_learning_rate: float | None = None,
        target_entropy: str | float = "auto",
        entropy_units: str = "squashed",
        policy_delay: int = 1,
        reward_scale: float = 1.0,
        critic_type: str = "gaussian",
        n_quantiles: int | None = None,
        top_quantiles_to_drop: int | None = None,
        risk: str = "neutral",
        clip_bound: str | float = "adaptive",
        tau_b: float | None = None,
        critic_loss: str = DEFAULT_CRITIC_LOSS,
        alpha_controller: dict[str, Any] | None = None,
        update_stats_window: int = 10_000,
        matmul_precision: str | None = None,
        update_order: str = "sb3",
        check_inputs: bool = True,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        top_quantiles_to_drop_per_net: int | None = None,
    ):
        check_critic_type(critic_type)
        if isinstance(policy, type) and not issubclass(policy, DSACPolicy):
            raise TypeError(
                f"policy must be 'MlpPolicy', 'CnnPolicy', 'MultiInputPolicy' or a DSACPolicy subclass, got {policy.__name__}"
                " (loading a file saved by another algorithm? load it with that algorithm's class)"
            )
        policy_kwargs = dict(policy_kwargs or {})
        # TQC's spellings: policy_kwargs=dict(n_quantiles=...) and top_quantiles_to_drop_per_net
        n_quantiles = _agree("n_quantiles", n_quantiles, "policy_kwargs['n_quantiles']", policy_kwargs.get("n_quantiles"), 25)
        top_quantiles_to_drop = _agree(
            "top_quantiles_to_drop",
            top_quantiles_to_drop,
            "top_quantiles_to_drop_per_net",
            top_quantiles_to_drop_per_net,
            None,
        )
        if policy_kwargs.setdefault("critic_type", critic_type) != critic_type:
            raise ValueError(
                f"critic_type={critic_type!r} and policy_kwargs['critic_type']={policy_kwargs['critic_type']!r} disagree"
            )
        policy_kwargs["n_quantiles"] = n_quantiles
        if isinstance(policy, str) or policy in POLICY_ALIASES.values():
            # Named, so that a saved model says which nets it has: a file of these classes that leaves one out was
            # saved while DSAC-T's were the default, and loads with them (file_defaults)
            policy_kwargs = naming_nets(policy_kwargs, DEFAULT_NET_ARCH, DEFAULT_ACTIVATION_FN)
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            supported_action_spaces=None,  # checked below, by DSAC's own error
            support_multi_env=True,
        )
        if self.env is not None and not isinstance(self.action_space, SUPPORTED_ACTION_SPACES):
            raise UnsupportedSpaceError(
                "DSAC needs a continuous action space: env.action_space must be a gymnasium.spaces.Box, "
                f"got {self.action_space}"
            )
        self.ent_coef = ent_coef
        self.ent_coef_learning_rate = ent_coef_learning_rate
        self.target_entropy = target_entropy
        self.entropy_units = entropy_units
        self.policy_delay = policy_delay
        self.reward_scale = reward_scale
        self.critic_type = critic_type
        self.n_quantiles = n_quantiles
        self.top_quantiles_to_drop = top_quantiles_to_drop
        self.risk = risk
        self.clip_bound = clip_bound
        self.tau_b = tau_b
        self.critic_loss = critic_loss
        self.alpha_controller = alpha_controller
        self.update_stats_window = update_stats_window
        self.matmul_precision = matmul_precision
        self.update_order = update_order
        self.check_inputs = check_inputs
        #: The state of the controller that drives alpha (a :class:`~sb3_dsac.callbacks.ControllerState`, or
        #: the plain dict a loaded file keeps until a controller takes it up); saved with the model
        self.alpha_controller_state: Mapping[str, Any] | None = None
        self.update_stats = UpdateStatistics(update_stats_window)
        #: alpha (:class:`~sb3_dsac.common.entropy.EntropyCoefficient`), built in ``_setup_model``
        self.temperature: EntropyCoefficient
        #: How this critic type is read, trained and valued, built in ``_setup_model``
        self.returns: ReturnDistribution
        #: Running mean ``sigma_bar`` of each critic's predicted std (DSAC-T); training state, saved
        self.return_std_bar: th.Tensor
        #: What to add to SB3's ``log pi`` to measure it in ``entropy_units``, set in ``_setup_model``
        self._log_prob_shift = 0.0

        if _init_setup_model:
            self._setup_model()  # checks the arguments first

    def _check_arguments(self) -> None:
        """
        Raise a ``ValueError`` naming the first invalid argument and what is allowed; sets nothing.
        It runs once, when the model is set up: ``DSAC.load(path, **kwargs)`` and rl-zoo3's
        ``--trained-agent`` set arguments after ``__init__``. The parts built from an argument
        (the critic type, the risk measure, the controller) refuse a bad one as they are built.
        """
        # tau = 0 freezes the target critics, as SAC allows
        if not is_finite_number(self.tau) or not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {self.tau!r}")
        if not is_finite_number(self.gamma) or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not is_positive_int(self.batch_size):
            raise ValueError(f"batch_size must be an integer >= 1, got {self.batch_size!r}")
        if not is_positive_int(self.buffer_size):
            raise ValueError(f"buffer_size must be an integer >= 1, got {self.buffer_size!r}")
        if not is_non_negative_int(self.learning_starts):
            raise ValueError(f"learning_starts must be an integer >= 0, got {self.learning_starts!r}")
        # 0: collect without training, as SB3 allows
        if not (is_non_negative_int(self.gradient_steps) or self.gradient_steps == -1):
            raise ValueError(
                f"gradient_steps must be an integer >= 0, or -1 (as many as env steps collected), got {self.gradient_steps!r}"
            )
        # 0 is allowed: rl-zoo3's enjoy loads models with learning_rate=0
        if not callable(self.learning_rate) and not (is_finite_number(self.learning_rate) and self.learning_rate >= 0):
            raise ValueError(f"learning_rate must be a float >= 0 or a schedule, got {self.learning_rate!r}")
        if initial_ent_coef(self.ent_coef) is None:
            raise ValueError(f"ent_coef must be a float > 0, 'auto' or 'auto_<initial value > 0>', got {self.ent_coef!r}")
        if self.ent_coef_learning_rate is not None and not is_positive_number(self.ent_coef_learning_rate):
            raise ValueError(
                f"ent_coef_learning_rate must be None (= learning_rate) or a float > 0, got {self.ent_coef_learning_rate!r}"
            )
        if self.target_entropy not in TARGET_ENTROPIES and not is_finite_number(self.target_entropy):
            raise ValueError(f"target_entropy must be one of {TARGET_ENTROPIES} or a float, got {self.target_entropy!r}")
        if self.entropy_units not in ENTROPY_UNITS:
            raise ValueError(f"entropy_units must be one of {ENTROPY_UNITS}, got {self.entropy_units!r}")
        if not is_positive_int(self.policy_delay):
            raise ValueError(f"policy_delay must be an integer >= 1, got {self.policy_delay!r}")
        if not is_positive_number(self.reward_scale):
            raise ValueError(f"reward_scale must be a finite float > 0, got {self.reward_scale!r}")
        if self.clip_bound != "adaptive" and not is_positive_number(self.clip_bound):
            raise ValueError(f"clip_bound must be 'adaptive' or a float > 0, got {self.clip_bound!r}")
        if self.tau_b is not None and (not is_finite_number(self.tau_b) or not 0.0 < self.tau_b <= 1.0):
            raise ValueError(f"tau_b must be None (= tau) or in (0, 1], got {self.tau_b!r}")
        self._critic_type_options()  # refuses another critic type's options
        # The critic is built from policy_kwargs: a loaded model keeps the one it was saved with (SB3's load
        # refuses other policy_kwargs; these two arguments would get past it)
        for name in ("critic_type", "n_quantiles"):
            built = (self.policy_kwargs or {}).get(name, getattr(self, name))
            if built != getattr(self, name):
                raise ValueError(
                    f"{name}={getattr(self, name)!r}, but this model's critic was built with {name}={built!r}: "
                    "a loaded model keeps its critic (train a new model for another one)"
                )
        if not is_positive_int(self.update_stats_window):
            raise ValueError(f"update_stats_window must be an integer >= 1, got {self.update_stats_window!r}")
        if self.matmul_precision not in MATMUL_PRECISIONS:
            raise ValueError(f"matmul_precision must be one of {MATMUL_PRECISIONS}, got {self.matmul_precision!r}")
        if self.update_order not in UPDATE_ORDERS:
            raise ValueError(f"update_order must be one of {UPDATE_ORDERS}, got {self.update_order!r}")

    def _critic_type_options(self) -> dict[str, Any]:
        """
        The arguments of this critic type (its :attr:`~ReturnDistribution.options`); a ``ValueError``
        for an option of another type that is not at its default.
        """
        own = CRITIC_TYPES[self.critic_type]
        for name, other in CRITIC_TYPES.items():
            for option in set(other.options) - set(own.options):
                default = inspect.signature(other.__init__).parameters[option].default
                if getattr(self, option) != default:
                    raise ValueError(
                        f"{option}={getattr(self, option)!r} needs critic_type={name!r} (this model's is {self.critic_type!r})"
                    )
        return {option: getattr(self, option) for option in own.options}

    def _build_from_arguments(self) -> None:
        """The critic type, the risk measure and the controller of the arguments (each refuses a bad one)."""
        #: How this critic type is read, trained and valued
        self.returns = CRITIC_TYPES[self.critic_type](**self._critic_type_options())
        self.risk_measure = RiskMeasure.parse(self.risk)
        #: The controller of ``alpha_controller``, attached to every :meth:`learn`
        self._alpha_controller_callback = self._controller_of_arguments()

    def _controller_of_arguments(self) -> AlphaController | None:
        """
        The controller of ``alpha_controller``, over the settings a YAML controller carried over to it
        (``_inherited_controller_config``, which :class:`~sb3_dsac.zoo.ZooDSAC` sets and the file keeps).
        """
        if self.alpha_controller is None:
            return None
        inherited = getattr(self, "_inherited_controller_config", {})
        return make_alpha_controller({**inherited, **self.alpha_controller})

    def _setup_model(self) -> None:
        self._check_arguments()
        self._build_from_arguments()
        # A new window size, or a history saved by 0.1.0 (without q_mean): rebuilt, keeping the values
        if self.update_stats.critic_loss.maxlen != self.update_stats_window or not hasattr(self.update_stats, "q_mean"):
            old, self.update_stats = self.update_stats, UpdateStatistics(self.update_stats_window)
            self.update_stats.extend_from(old)
        given_kwargs = self.replay_buffer_kwargs
        if (
            self.replay_buffer_class in (None, DSACReplayBuffer)
            and self.n_steps == 1
            and isinstance(self.observation_space, spaces.Box)
        ):
            self.replay_buffer_class = DSACReplayBuffer
            if self._vec_normalize_env is not None:  # it normalises the stored raw observations in float64
                # For this buffer only, not saved: a model loaded with or without VecNormalize chooses again
                self.replay_buffer_kwargs = {"float32_observations": False, **given_kwargs}
        super()._setup_model()
        torch_private.warn_if_missing()  # after SB3 built the optimisers: the probe's own costs nothing more
        self.replay_buffer_kwargs = given_kwargs
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        space = self.observation_space
        self._cast_observations = isinstance(space, spaces.Box) and not is_image_space(space) and space.dtype == np.float64
        # Cached parameter lists for the hot path (not saved: rebuilt here after loading)
        self._actor_parameters = list(self.actor.parameters())
        self._critic_parameters = list(self.critic.parameters())
        self._critic_target_parameters = list(self.critic_target.parameters())

        self._log_prob_shift = log_prob_shift(self.action_space, self.entropy_units)  # type: ignore[arg-type]
        self.target_entropy = self._resolve_target_entropy()
        #: The units of the float ``target_entropy`` (saved: a load with other ``entropy_units`` converts it)
        self._target_entropy_units = self.entropy_units
        alpha_lr = self.lr_schedule(1) if self.ent_coef_learning_rate is None else self.ent_coef_learning_rate
        self.temperature = EntropyCoefficient(self.ent_coef, self.target_entropy, alpha_lr, self.device)
        # The dual update's switch, saved as a plain attribute (development files before 0.2.0 kept it as the
        # tensor temperature.frozen_flag, which load then assigns: see EntropyCoefficient.frozen_flag)
        self.temperature.frozen = bool(self.__dict__.pop("ent_coef_frozen", False))
        # Negative: not initialised yet, the first batch sets it (DSAC-T)
        self.return_std_bar = th.full((self.critic.n_critics,), -1.0, device=self.device)

    def _resolve_target_entropy(self) -> float:
        """
        The target entropy in the units of ``entropy_units``. ``"auto"``: ``-dim(A)`` in SB3's squashed
        [-1, 1] action units (SB3 SAC). ``"reference"``: the DSAC-T reference's ``-dim(A)`` in the
        environment's action units, which in squashed units is ``-dim(A) - sum log((high - low) / 2)``
        (the same where the bounds are +-1). A float is in ``entropy_units``, or, loaded from a file that
        had other units, converted from those (the same target, measured in the new units).
        """
        action_space: spaces.Box = self.action_space  # type: ignore[assignment]
        minus_dim = -float(np.prod(action_space.shape))
        if self.target_entropy == "auto":
            return minus_dim - self._log_prob_shift
        if self.target_entropy == "reference":
            return minus_dim + log_prob_shift(action_space, "env") - self._log_prob_shift
        units = getattr(self, "_target_entropy_units", None) or self.entropy_units  # None: given with these units
        if units == self.entropy_units:
            return float(self.target_entropy)
        return float(self.target_entropy) + log_prob_shift(action_space, units) - self._log_prob_shift

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDSAC],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfDSAC:
        """
        SB3's ``load``; a ``target_entropy`` given here is in the ``entropy_units`` the model loads with, and
        a file saved before a default changed loads with the value it was saved with (:func:`file_defaults`).
        """
        objects = custom_objects or {}
        if "target_entropy" in kwargs or "target_entropy" in objects:
            kwargs["_target_entropy_units"] = None
        saved = saved_settings(path)
        pinned = file_defaults(saved)
        # The file's policy_kwargs with the nets it left out: as a custom object (SB3's load refuses policy_kwargs
        # in kwargs that differ from the file's), and in place of the file's own given in kwargs; none where
        # policy_kwargs are a custom object
        policy_kwargs = pinned.pop("policy_kwargs", None)
        if policy_kwargs is not None and "policy_kwargs" not in objects:
            custom_objects = {**objects, "policy_kwargs": policy_kwargs}
            if kwargs.get("policy_kwargs") == saved["policy_kwargs"]:
                kwargs["policy_kwargs"] = policy_kwargs
        # SB3 applies a custom object only to a key the file has: one that stands in for a file default goes in kwargs
        kwargs.update({name: objects.get(name, value) for name, value in pinned.items() if name not in kwargs})
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    # --- alpha: one object, :attr:`temperature`; SB3 SAC's names and the names of saved files as views ---

    @property
    def log_ent_coef(self) -> th.Tensor:
        """``log(alpha)`` (SB3 SAC's attribute), a view of :attr:`temperature`."""
        return self.temperature.log_ent_coef

    @property
    def ent_coef_optimizer(self) -> th.optim.Adam | None:
        """The optimiser of the learned alpha (SB3 SAC's attribute), a view of :attr:`temperature`."""
        return self.temperature.optimizer

    @property
    def ent_coef_value(self) -> float:
        """The entropy coefficient alpha that the next update uses."""
        return self.temperature.value

    @property
    def learns_ent_coef(self) -> bool:
        """Whether the dual (target-entropy) update is driving alpha."""
        return self.temperature.learns

    def set_ent_coef(self, value: float) -> None:
        """Set alpha from outside (a controller) and switch the dual update off; see :meth:`EntropyCoefficient.set`."""
        self.temperature.set(value)

    def unfreeze_ent_coef(self) -> None:
        """Let the dual (target-entropy) update drive alpha again (``ent_coef="auto"`` only)."""
        self.temperature.unfreeze()

    # --- The update ----------------------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        with float32_matmul_precision(self.matmul_precision):
            self._train(gradient_steps, batch_size)

    def _train(self, gradient_steps: int, batch_size: int) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None and self.ent_coef_learning_rate is None:
            optimizers.append(self.ent_coef_optimizer)  # on the schedule, as SB3 SAC's
        elif self.ent_coef_optimizer is not None:  # a loaded optimiser's state holds the rate it was saved with
            update_learning_rate(self.ent_coef_optimizer, self.ent_coef_learning_rate)
        self._update_learning_rate(optimizers)
        if self.ent_coef_optimizer is not None:
            self.logger.record("train/ent_coef_learning_rate", self.ent_coef_optimizer.param_groups[0]["lr"])

        critic_stats: list[CriticStats] = []
        actor_stats: list[ActorStats] = []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self._as_float32(self.replay_buffer.sample(batch_size, env=self._vec_normalize_env))  # type: ignore[union-attr]
            if self.use_sde:
                self.actor.reset_noise()
            ent_coef = self.temperature.tensor()
            actor_update = self._steps_actor(self._n_updates)
            actor_stat: ActorStats | None = None
            if actor_update and self.update_order == "reference":
                critic_stat, actor_stat = self._joint_step(replay_data, ent_coef)
            else:
                critic_stat = self._critic_step(replay_data, ent_coef)
                if actor_update:
                    actor_stat = self._actor_step(replay_data.observations, ent_coef)
            critic_stats.append(critic_stat)
            if actor_stat is not None:
                actor_stats.append(actor_stat)
                self._update_target()

        if not critic_stats:  # train(0), which SB3 SAC also allows: nothing was updated
            self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
            return
        self._record_stats(
            th.stack([th.stack(stats) for stats in critic_stats]).cpu().numpy(),
            th.stack([th.stack(stats) for stats in actor_stats]).cpu().numpy() if actor_stats else None,
        )

    def _steps_actor(self, update: int) -> bool:
        """
        Whether update ``update`` (counted from 1, as ``_n_updates``) steps the actor, alpha and the
        target critics: every ``policy_delay``-th, from the ``policy_delay``-th on in SB3's order, from
        the first on in the reference's (``dsac_v2.py`` counts from 0: ``iteration % delay_update == 0``).
        """
        return (update - self._actor_phase) % self.policy_delay == 0

    @property
    def _actor_phase(self) -> int:
        """The offset of the actor's updates in the count from 1: 0 in SB3's order (``k, 2k, ...``), 1 in the reference's."""
        return 1 if self.update_order == "reference" else 0

    def _policy_sample(self, observations: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``a ~ pi(s)`` and ``log pi(a|s)``, ``(batch, 1)``, in the units of ``entropy_units``."""
        actions, log_prob = self.actor.action_log_prob(observations)
        log_prob = log_prob.reshape(-1, 1)
        if self._log_prob_shift:
            log_prob = log_prob + self._log_prob_shift
        return actions, log_prob

    def _as_float32(self, replay_data: ReplayBufferSamples) -> ReplayBufferSamples:
        """
        Float64 Box observations (MuJoCo's) cast once per batch instead of in each of the five
        feature extractions of an update; preprocessing would cast them the same way.
        """
        if not self._cast_observations:
            return replay_data
        return replay_data._replace(
            observations=replay_data.observations.float(), next_observations=replay_data.next_observations.float()
        )

    def _soft_td_target(self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor) -> tuple[th.Tensor, SoftTDTarget]:
        """The target critics' output at ``(s', a' ~ pi(s'))`` and the shared parts of the soft TD target (no gradients)."""
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions, next_log_prob = self._policy_sample(replay_data.next_observations)
            next_out = self.critic_target(replay_data.next_observations, next_actions)
            target = SoftTDTarget(
                rewards=self.reward_scale * replay_data.rewards,
                not_done_discount=(1.0 - replay_data.dones) * discounts,
                entropy_term=ent_coef * next_log_prob,
            )
        return next_out, target

    def _critic_loss(
        self, out: th.Tensor, next_out: th.Tensor, target: SoftTDTarget, ent_coef: th.Tensor
    ) -> tuple[th.Tensor, "CriticStats"]:
        """The critic type's loss of the critics' output at ``(s, a)``, after ``sigma_bar`` took in its std."""
        with th.no_grad():
            mean, std = (moment.detach() for moment in self.returns.moments(out))  # the Gaussian's are views of out
            tau_b = self.tau if self.tau_b is None else self.tau_b
            self.return_std_bar.copy_(update_running_std(self.return_std_bar, std, tau_b))
        critic_loss = self.returns.loss(out, next_out, target, self.return_std_bar)
        stats = CriticStats(critic_loss.detach(), std.square().mean(), std.mean(), std.min(), mean.mean(), ent_coef[0])
        return critic_loss, stats

    def _actor_loss(self, log_prob: th.Tensor, out_pi: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        """``mean(alpha log pi(a|s) - value(s, a))`` with ``a ~ pi(s)``, the value read from the critics' output ``out_pi``."""
        return (ent_coef * log_prob - self.returns.policy_value(out_pi, self.risk_measure)).mean()

    def _critic_step(self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor) -> "CriticStats":
        """One gradient step of the critics; the critic type gives the loss, everything else is shared."""
        next_out, target = self._soft_td_target(replay_data, ent_coef)
        out = self.critic(replay_data.observations, replay_data.actions)
        critic_loss, stats = self._critic_loss(out, next_out, target, ent_coef)
        zero_grad(self.critic.optimizer)
        critic_loss.backward()
        optimizer_step(self.critic.optimizer)
        return stats

    def _actor_step(self, observations: th.Tensor, ent_coef: th.Tensor) -> "ActorStats":
        """One gradient step of the actor ``mean(alpha log pi - value)``, then the temperature's own step."""
        actions_pi, log_prob = self._policy_sample(observations)
        actor_loss = self._actor_loss(log_prob, self.critic(observations, actions_pi), ent_coef)
        zero_grad(self.actor.optimizer)
        self._actor_backward(actor_loss)
        optimizer_step(self.actor.optimizer)
        return ActorStats(actor_loss.detach(), self.temperature.update(log_prob))

    def _actor_backward(self, actor_loss: th.Tensor) -> None:
        """
        The actor loss's gradients for the actor's trainable parameters only: the critic weights get none from it.
        The ones a user froze (``requires_grad_(False)``, at any time) are left out, as SAC's ``backward()`` leaves them.
        """
        trainable = [parameter for parameter in self._actor_parameters if parameter.requires_grad]
        if trainable:
            actor_loss.backward(inputs=trainable)

    def _joint_step(self, replay_data: ReplayBufferSamples, ent_coef: th.Tensor) -> tuple["CriticStats", "ActorStats"]:
        """
        ``update_order="reference"``: the critic and actor losses both on the critics before their
        step (DSAC-T's order), so the critics read the observations once for both (the first layer's
        product with them is shared); then both backward passes, both steps and the temperature's.
        """
        next_out, target = self._soft_td_target(replay_data, ent_coef)
        actions_pi, log_prob = self._policy_sample(replay_data.observations)
        out, out_pi = self.critic.forward_branches(replay_data.observations, (replay_data.actions, actions_pi))
        critic_loss, critic_stats = self._critic_loss(out, next_out, target, ent_coef)
        actor_loss = self._actor_loss(log_prob, out_pi, ent_coef)
        zero_grad(self.critic.optimizer)
        critic_loss.backward()  # reaches the critics only: out reads the replay actions
        zero_grad(self.actor.optimizer)
        self._actor_backward(actor_loss)
        optimizer_step(self.critic.optimizer)
        optimizer_step(self.actor.optimizer)
        return critic_stats, ActorStats(actor_loss.detach(), self.temperature.update(log_prob))

    def _update_target(self) -> None:
        """Polyak update of the target critics: ``target <- (1 - tau) target + tau online``."""
        with th.no_grad():
            torch_private.lerp_(self._critic_target_parameters, self._critic_parameters, self.tau)
            if self.batch_norm_stats:
                torch_private.copy_(self.batch_norm_stats_target, self.batch_norm_stats)

    def _record_stats(self, critic_stats: np.ndarray, actor_stats: np.ndarray | None) -> None:
        """Check, log the means over this ``train()`` call and extend :attr:`update_stats` (one host sync)."""
        self._check_finite(critic_stats, CriticStats._fields, first_update=self._n_updates - len(critic_stats) + 1, every=1)
        if actor_stats is not None:
            first_actor_update = self._n_updates - len(critic_stats) + 1
            first_actor_update += (self._actor_phase - first_actor_update) % self.policy_delay
            self._check_finite(actor_stats, ActorStats._fields, first_update=first_actor_update, every=self.policy_delay)
        stats = CriticStats(*critic_stats.T)
        self.update_stats.critic_loss.extend(stats.critic_loss.tolist())
        self.update_stats.return_variance.extend(stats.return_variance.tolist())
        self.update_stats.q_mean.extend(stats.q_mean.tolist())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", float(np.mean(stats.ent_coef)))
        self.logger.record("train/critic_loss", float(np.mean(stats.critic_loss)))
        self.logger.record("train/return_std", float(np.mean(stats.return_std)))
        self.logger.record("train/return_std_min", float(np.min(stats.return_std_min)))
        self.logger.record("train/q_mean", float(np.mean(stats.q_mean)))
        self.logger.record("train/target_entropy", self.temperature.target_entropy)
        if actor_stats is not None:
            self.logger.record("train/actor_loss", float(np.mean(actor_stats[:, 0])))
            if self.temperature.learns:
                self.logger.record("train/ent_coef_loss", float(np.mean(actor_stats[:, 1])))

    def _check_finite(self, stats: np.ndarray, names: tuple[str, ...], first_update: int, every: int) -> None:
        """Stop training with an error naming the first non-finite quantity and its gradient step."""
        bad = np.argwhere(~np.isfinite(stats))
        if len(bad) == 0:
            return
        row, column = bad[0]
        raise NonFiniteError(
            f"DSAC: {names[column]} became {stats[row, column]} at gradient step {first_update + row * every} "
            f"(env step {self.num_timesteps}); lower the learning rate or reward_scale, or check the environment"
        )

    def _store_transition(self, replay_buffer: ReplayBuffer, buffer_action: np.ndarray, new_obs: Any, reward: np.ndarray,
                          dones: np.ndarray, infos: list[dict[str, Any]]) -> None:  # fmt: skip
        if self.check_inputs:
            _check_finite_input("reward", reward, self.num_timesteps)
            _check_finite_input("observation", new_obs, self.num_timesteps)
            _check_finite_input("observation", self._last_obs, self.num_timesteps)
            # A finished episode's last observation reaches the buffer through its info (the VecEnv has reset)
            for done, info in zip(dones, infos, strict=True):
                if done and info.get("terminal_observation") is not None:
                    _check_finite_input("terminal observation", info["terminal_observation"], self.num_timesteps)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def learn(
        self: SelfDSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DSAC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDSAC:
        controller = self._make_alpha_controller()
        if controller is not None:
            callback = [*_as_list(callback), controller]
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _make_alpha_controller(self) -> BaseCallback | None:
        """The controller of the ``alpha_controller`` argument, attached to every :meth:`learn`."""
        return self._alpha_controller_callback

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        drivers = [type(cb).__name__ for cb in _flatten(callback) if getattr(cb, "drives_alpha", False)]
        if len(drivers) > 1:
            raise ValueError(
                f"two alpha controllers would drive alpha in one run ({', '.join(drivers)}): pass one, either as a callback "
                "or as the alpha_controller argument"
            )
        return super()._init_callback(callback, progress_bar)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "actor",
            "critic",
            "critic_target",
            "temperature",
            "returns",
            "_cast_observations",
            "_log_prob_shift",
            "_alpha_controller_callback",
            "risk_measure",
            "_actor_parameters",
            "_critic_parameters",
            "_critic_target_parameters",
            "batch_norm_stats",
            "batch_norm_stats_target",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The names of version 0.1.0 files, so that they load
        state_dicts = ["policy", "actor.optimizer", "critic.optimizer"]
        if self.ent_coef_optimizer is not None:
            state_dicts.append("ent_coef_optimizer")
        return state_dicts, ["log_ent_coef", "return_std_bar"]

    def save(self, path: Any, exclude: Iterable[str] | None = None, include: Iterable[str] | None = None) -> None:
        # The dual update's switch goes with the plain attributes (version 0.1.0's name): a tensor
        # would be loaded onto the model's device and read back from there at every actor update
        self.ent_coef_frozen = self.temperature.frozen
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            del self.ent_coef_frozen


class CriticStats(NamedTuple):
    """What one critic step reports (detached tensors; one host sync per ``train()``)."""

    critic_loss: th.Tensor
    #: Batch mean of the predicted return variance (mean over the critics)
    return_variance: th.Tensor
    return_std: th.Tensor
    #: The smallest std any critic predicted in the batch: where DSAC-T's variance-weighted loss weighs one
    #: sample most, by ``(sigma_bar^2 + eps) / (sigma^2 + eps)``
    return_std_min: th.Tensor
    q_mean: th.Tensor
    ent_coef: th.Tensor


class ActorStats(NamedTuple):
    """What one actor step reports."""

    actor_loss: th.Tensor
    #: 0 when alpha is not learned
    ent_coef_loss: th.Tensor


class NonFiniteError(FloatingPointError, ValueError):
    """A loss or training statistic became NaN or inf. Also a ``ValueError``, so that rl-zoo3's
    Optuna objective prunes a diverging trial instead of stopping the study."""


class UnsupportedSpaceError(AssertionError, TypeError):
    """An action space DSAC cannot act in. An ``AssertionError`` as SB3 signals an unsupported space
    (``supported_action_spaces``), and a ``TypeError``, as DSAC raised it before."""


def _agree(name: str, value: Any, other_name: str, other: Any, default: Any) -> Any:
    """One setting that two spellings can give: either, both if equal, else the default."""
    if value is not None and other is not None and value != other:
        raise ValueError(f"{name}={value!r} and {other_name}={other!r} disagree: give one")
    return value if value is not None else other if other is not None else default


def _as_list(callback: MaybeCallback) -> list[Any]:
    return [] if callback is None else list(callback) if isinstance(callback, list) else [callback]


def _flatten(callback: Any) -> list[Any]:
    """Every callback of a callback, a list or a ``CallbackList``, nested ones included."""
    found = []
    for cb in _as_list(callback):
        found += _flatten(cb.callbacks) if hasattr(cb, "callbacks") and isinstance(cb.callbacks, list) else [cb]
    return found


def _check_finite_input(name: str, value: Any, step: int) -> None:
    """Raise ``ValueError`` if an environment output holds NaN or inf (integer arrays cannot)."""
    arrays = value.items() if isinstance(value, dict) else [("", value)]
    for key, array in arrays:
        array = np.asarray(array)
        if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
            where = f" (key {key!r})" if key else ""
            raise ValueError(
                f"DSAC: the environment returned a non-finite {name}{where} at env step {step}: {array.ravel()[:8]}; "
                "fix or wrap the environment (e.g. VecCheckNan), or pass check_inputs=False to store it anyway"
            )
