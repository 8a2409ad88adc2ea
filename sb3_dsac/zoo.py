"""
rl-zoo3 integration: ``--algo dsac``, its default hyperparameter file, an Optuna sampler.

:func:`register_rl_zoo3` is the one place that touches rl-zoo3. It runs

- from the start-up hook that the install puts in site-packages (``sb3_dsac_zoo.pth``; editable installs
  too), the moment ``rl_zoo3`` is imported, so the bare ``python -m rl_zoo3.train --algo dsac`` works;
  set ``SB3_DSAC_NO_ZOO_REGISTRATION=1`` to switch it off;
- from the wrapper ``python -m sb3_dsac.train ...`` (rl-zoo3's documented pattern for sbx), which
  works where the hook is not installed (``PYTHONPATH`` checkouts) or is switched off.

It adds ``"dsac"`` to ``rl_zoo3.utils.ALGOS`` (as :class:`ZooDSAC`), ``HYPERPARAMS_SAMPLER`` and
``HYPERPARAMS_CONVERTER``, and makes ``ExperimentManager`` read this package's
``hyperparams/dsac.yml`` when ``--algo dsac`` runs without ``-conf`` (rl-zoo3 looks only in its
own folder). All of it or nothing: a failure on another rl-zoo3 version leaves rl-zoo3 as it was
and warns once. Other algorithms are untouched.
"""

import functools
import warnings
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_dsac.callbacks import BASE_PARAMS, CONTROLLERS, AlphaController
from sb3_dsac.dsac.dsac import DSAC

#: The Optuna-sampled controllers: the two variance-adaptive rules that use beta and the band.
SAMPLED_CONTROLLERS = ("linear_adaptive", "exponential_adaptive")
#: Trial parameters that belong to the controller, not to the SAC-style converter (``v_high``: studies before
#: ``v_high_fraction``, which still replay)
CONTROLLER_PARAMS = ("controller", "beta", "v_low", "v_high_fraction", "v_high")
#: The sampler's V bounds on the relative scale: ``v_low`` in [V_LOW_MIN, V_LOW_MAX], ``v_high`` in
#: [BAND_MIN_RATIO * v_low, V_HIGH_MAX]
V_LOW_MIN, V_LOW_MAX, BAND_MIN_RATIO, V_HIGH_MAX = 1e-3, 1.0, 1.1, 20.0


def default_config_path() -> Path:
    """``hyperparams/dsac.yml``: inside the installed package, else at the root of a source checkout."""
    package_dir = Path(__file__).resolve().parent
    installed = package_dir / "hyperparams" / "dsac.yml"
    return installed if installed.is_file() else package_dir.parent / "hyperparams" / "dsac.yml"


def v_high_of(v_low: float, fraction: float) -> float:
    """
    The band's upper bound at ``fraction`` of the way, on a log scale, from ``BAND_MIN_RATIO * v_low`` to
    ``V_HIGH_MAX`` (0: the narrowest band, 1: the widest).
    """
    lowest = BAND_MIN_RATIO * v_low
    return float(lowest * (V_HIGH_MAX / lowest) ** fraction)


def controller_from_params(params: dict[str, Any]) -> dict[str, Any]:
    """The ``alpha_controller`` argument of a trial's controller parameters (``v_high`` itself in older studies)."""
    v_high = params["v_high"] if "v_high" in params else v_high_of(params["v_low"], params["v_high_fraction"])
    return dict(kind=params["controller"], beta=params["beta"], v_low=params["v_low"], v_high=v_high)


def sample_dsac_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    rl-zoo3's SAC search space plus the controller: its variant, beta, V_low and V_high.

    The bounds are on the default scale of ``V`` (``variance_scale="relative"``: 1 is the level of the
    first epoch after learning starts): ``v_low`` in [0.001, 1] (log) and ``v_high`` in [1.1 v_low, 20] (log,
    so ``V_low < V_high`` holds for every trial), drawn as ``v_high_fraction`` in [0, 1], where it lies on that
    range (:func:`v_high_of`): a parameter whose range moved with ``v_low`` was left out of the space that
    rl-zoo3's multivariate TPE models jointly, and sampled on its own. The controller reaches the model as
    DSAC's ``alpha_controller`` argument; a YAML controller of the env's preset gives the other arguments.
    """
    from rl_zoo3.hyperparams_opt import sample_sac_params

    hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)
    params = dict(
        controller=trial.suggest_categorical("controller", list(SAMPLED_CONTROLLERS)),
        beta=trial.suggest_float("beta", 1e-3, 10.0, log=True),
        v_low=trial.suggest_float("v_low", V_LOW_MIN, V_LOW_MAX, log=True),
        v_high_fraction=trial.suggest_float("v_high_fraction", 0.0, 1.0),
    )
    hyperparams["alpha_controller"] = controller_from_params(params)
    trial.set_user_attr("v_high", hyperparams["alpha_controller"]["v_high"])  # as rl-zoo3 records gamma
    return hyperparams


def convert_dsac_params(params: dict[str, Any]) -> dict[str, Any]:
    """Trial parameters -> DSAC hyperparameters (``--trial-id`` replays a stored trial with this)."""
    from rl_zoo3.hyperparams_opt import convert_offpolicy_params

    sac_params = {key: value for key, value in params.items() if key not in CONTROLLER_PARAMS}
    hyperparams = convert_offpolicy_params(sac_params)
    if "controller" in params:
        hyperparams["alpha_controller"] = controller_from_params(params)
    return hyperparams


class ZooDSAC(DSAC):
    """
    DSAC as rl-zoo3 builds it: a controller from the YAML ``callback:`` entry and one from
    ``alpha_controller`` (an Optuna trial's sample) become one controller.

    rl-zoo3 rebuilds YAML callbacks with fixed arguments for every trial, while the sampler's
    controller reaches the model as ``alpha_controller``. That controller is the run's; the YAML
    controller's settings that ``alpha_controller`` does not give (signal, scale, window, epoch,
    initial alpha, clamps; and its rule's own arguments when the kind is the same) carry over, so a
    sampled ``beta`` and band tune the YAML's controller. The YAML controller is dropped, with a warning.
    The carried-over settings are saved with the model, so a later ``learn()`` (of this model or of one
    loaded from its file, with this class or with :class:`~sb3_dsac.DSAC`) drives alpha with the same
    controller.
    """

    def learn(self, total_timesteps: int, callback: MaybeCallback = None, *args: Any, **kwargs: Any) -> "ZooDSAC":
        if self.alpha_controller is not None:
            replaced: list[AlphaController] = []
            callback = _without_controllers(callback, replaced)
            if replaced:
                warnings.warn(
                    f"alpha_controller={self.alpha_controller!r} replaces the {type(replaced[0]).__name__} callback "
                    "passed to learn()",
                    stacklevel=2,
                )
                same_kind = CONTROLLERS[self.alpha_controller["kind"]] is type(replaced[0])
                self._inherited_controller_config = {
                    k: v for k, v in replaced[0].config.items() if k in BASE_PARAMS or same_kind
                }
                self._alpha_controller_callback = self._controller_of_arguments()
        return super().learn(total_timesteps, callback, *args, **kwargs)


def _without_controllers(callback: Any, removed: list[AlphaController]) -> Any:
    """``callback`` without its AlphaController parts (None if nothing is left); those go to ``removed``."""
    if isinstance(callback, AlphaController):
        removed.append(callback)
        return None
    if isinstance(callback, list | CallbackList):
        callbacks = callback.callbacks if isinstance(callback, CallbackList) else callback
        kept = [cb for cb in (_without_controllers(cb, removed) for cb in callbacks) if cb is not None]
        if len(kept) == len(callbacks) and all(a is b for a, b in zip(kept, callbacks, strict=True)):
            return callback
        return (CallbackList(kept) if isinstance(callback, CallbackList) else kept) if kept else None
    return callback


def register_rl_zoo3() -> None:
    """
    Make ``dsac`` an rl-zoo3 algorithm (idempotent), all at once: every piece is checked before any
    is installed, so a failure leaves rl-zoo3 untouched (it raises; the start-up hook turns it into one warning).
    """
    from rl_zoo3 import exp_manager, hyperparams_opt, utils

    registries = (utils.ALGOS, hyperparams_opt.HYPERPARAMS_SAMPLER, hyperparams_opt.HYPERPARAMS_CONVERTER)
    if not all(isinstance(registry, dict) for registry in registries):
        raise TypeError("this rl-zoo3 has no ALGOS / HYPERPARAMS_SAMPLER / HYPERPARAMS_CONVERTER dicts")
    manager = exp_manager.ExperimentManager
    init = manager.__init__
    if not getattr(init, "_sb3_dsac_default_config", False):
        import inspect

        parameters = list(inspect.signature(init).parameters)
        if parameters[:3] != ["self", "args", "algo"] or "config" not in parameters:
            raise TypeError(
                f"ExperimentManager.__init__{inspect.signature(init)} has no (args, algo, ..., config=...) signature"
            )
        init = _with_default_config(init)
    if not default_config_path().is_file():
        raise FileNotFoundError(f"DSAC's hyperparameter file is missing: {default_config_path()}")
    # Nothing can fail from here on
    utils.ALGOS["dsac"] = ZooDSAC
    hyperparams_opt.HYPERPARAMS_SAMPLER["dsac"] = sample_dsac_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["dsac"] = convert_dsac_params
    manager.__init__ = init


class _TrialZero(int):
    """Trial number 0 that is true in a boolean test (rl-zoo3 reads ``--trial-id`` with ``if self.trial_id:``)."""

    def __bool__(self) -> bool:
        return True


def _with_default_config(init: Any) -> Any:
    @functools.wraps(init)
    def __init__(self: Any, args: Any, algo: str, *rest: Any, **kwargs: Any) -> None:
        if algo == "dsac" and kwargs.get("config") is None:
            kwargs["config"] = str(default_config_path())
        init(self, args, algo, *rest, **kwargs)
        if algo == "dsac" and type(getattr(self, "trial_id", None)) is int and self.trial_id == 0:
            # rl-zoo3 tests ``if self.trial_id:``, which skips trial 0: a 0 that tests true replays it
            self.trial_id = _TrialZero(0)

    __init__._sb3_dsac_default_config = True  # type: ignore[attr-defined]
    return __init__
