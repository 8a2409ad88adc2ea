"""
rl-zoo3 integration: ``--algo dsac``, its default hyperparameter file, an Optuna sampler.

:func:`register_rl_zoo3` is the one place that touches rl-zoo3. It runs

- from the start-up hook the wheel installs (``sb3_dsac_zoo.pth``), the moment ``rl_zoo3`` is
  imported, so the bare ``python -m rl_zoo3.train --algo dsac`` works; set
  ``SB3_DSAC_NO_ZOO_REGISTRATION=1`` to switch it off;
- from the wrapper ``python -m sb3_dsac.train ...`` (rl-zoo3's documented pattern for sbx), which
  works where the hook is not installed (editable installs, ``PYTHONPATH`` checkouts).

It adds ``"dsac"`` to ``rl_zoo3.utils.ALGOS``, ``HYPERPARAMS_SAMPLER`` and
``HYPERPARAMS_CONVERTER``, and makes ``ExperimentManager`` read this package's
``hyperparams/dsac.yml`` when ``--algo dsac`` runs without ``-conf`` (rl-zoo3 looks only in its
own folder). Other algorithms are untouched.
"""

import functools
from pathlib import Path
from typing import Any

#: The Optuna-sampled controllers: the two variance-adaptive rules that use beta and the band.
SAMPLED_CONTROLLERS = ("linear_adaptive", "exponential_adaptive")
#: Trial parameters that belong to the controller, not to the SAC-style converter.
CONTROLLER_PARAMS = ("controller", "beta", "v_low", "v_high")


def default_config_path() -> Path:
    """``hyperparams/dsac.yml``: inside the installed package, else at the root of a source checkout."""
    package_dir = Path(__file__).resolve().parent
    installed = package_dir / "hyperparams" / "dsac.yml"
    return installed if installed.is_file() else package_dir.parent / "hyperparams" / "dsac.yml"


def controller_from_params(params: dict[str, Any]) -> dict[str, Any]:
    """The ``alpha_controller`` argument of a trial's controller parameters."""
    return dict(kind=params["controller"], beta=params["beta"], v_low=params["v_low"], v_high=params["v_high"])


def sample_dsac_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    rl-zoo3's SAC search space plus the controller: its variant, beta, V_low and V_high.

    ``v_high`` is drawn above ``v_low`` (a range that starts at ``1.1 v_low``), so ``V_low < V_high``
    holds for every trial. The controller reaches the model as DSAC's ``alpha_controller`` argument.
    """
    from rl_zoo3.hyperparams_opt import sample_sac_params

    hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)
    controller = trial.suggest_categorical("controller", list(SAMPLED_CONTROLLERS))
    beta = trial.suggest_float("beta", 1e-3, 10.0, log=True)
    v_low = trial.suggest_float("v_low", 1e-3, 1.0, log=True)
    v_high = trial.suggest_float("v_high", 1.1 * v_low, 20.0, log=True)
    hyperparams["alpha_controller"] = controller_from_params(dict(controller=controller, beta=beta, v_low=v_low, v_high=v_high))
    return hyperparams


def convert_dsac_params(params: dict[str, Any]) -> dict[str, Any]:
    """Trial parameters -> DSAC hyperparameters (``--trial-id`` replays a stored trial with this)."""
    from rl_zoo3.hyperparams_opt import convert_offpolicy_params

    sac_params = {key: value for key, value in params.items() if key not in CONTROLLER_PARAMS}
    hyperparams = convert_offpolicy_params(sac_params)
    if "controller" in params:
        hyperparams["alpha_controller"] = controller_from_params(params)
    return hyperparams


def register_rl_zoo3() -> None:
    """Make ``dsac`` an rl-zoo3 algorithm (idempotent)."""
    from rl_zoo3 import exp_manager, hyperparams_opt, utils

    from sb3_dsac import DSAC

    utils.ALGOS["dsac"] = DSAC
    hyperparams_opt.HYPERPARAMS_SAMPLER["dsac"] = sample_dsac_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["dsac"] = convert_dsac_params
    manager = exp_manager.ExperimentManager
    if not getattr(manager.__init__, "_sb3_dsac_default_config", False):
        manager.__init__ = _with_default_config(manager.__init__)


def _with_default_config(init: Any) -> Any:
    @functools.wraps(init)
    def __init__(self: Any, args: Any, algo: str, *rest: Any, **kwargs: Any) -> None:
        if algo == "dsac" and kwargs.get("config") is None:
            kwargs["config"] = str(default_config_path())
        init(self, args, algo, *rest, **kwargs)

    __init__._sb3_dsac_default_config = True  # type: ignore[attr-defined]
    return __init__
