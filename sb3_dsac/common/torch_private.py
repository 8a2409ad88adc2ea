"""
The private torch APIs that sb3-dsac calls, in one place, each with its public fallback.

The update calls torch's foreach and fused-Adam kernels directly (``th._foreach_lerp_``,
``th._fused_adam_``, ...) and reads the optimiser hook registries to know when it may
(:mod:`sb3_dsac.common.optim`). None of them is public: any torch release may rename or drop
one. Where one is missing, its fallback here gives the same numbers through public calls
(a loop of in-place tensor methods, ``optimizer.step()``), slower; the first DSAC model built then
warns, naming what is missing (:func:`missing`, also read as ``MISSING``), and
``tests/test_torch_private.py`` fails, so that a torch upgrade that drops one is seen rather than
felt as a slower update. The check waits for a model because it builds an optimiser, and torch's
first optimiser imports ``torch._dynamo`` (seconds): an import of sb3-dsac alone (the rl-zoo3
start-up hook's, for every rl-zoo3 command) does not pay for it.
"""

import functools
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch as th
from torch.optim import optimizer as torch_optimizer

#: The private torch functions called here, by name
PRIVATE_FUNCTIONS = ("_foreach_lerp_", "_foreach_copy_", "_foreach_add_", "_fused_adam_", "_fused_adamw_")
#: The optimiser hook registries read here: ``torch.optim.optimizer``'s global ones, and each optimiser's own
GLOBAL_HOOKS = ("_global_optimizer_pre_hooks", "_global_optimizer_post_hooks")
OPTIMIZER_HOOKS = ("_optimizer_step_pre_hooks", "_optimizer_step_post_hooks")


@functools.cache
def missing() -> tuple[str, ...]:
    """What this torch lacks of the private APIs above (empty on the torch versions sb3-dsac is tested with)."""
    probe = th.optim.SGD([th.zeros(1, requires_grad=True)], lr=0.0)
    return (
        *(f"torch.{name}" for name in PRIVATE_FUNCTIONS if not hasattr(th, name)),
        *(f"torch.optim.optimizer.{name}" for name in GLOBAL_HOOKS if not hasattr(torch_optimizer, name)),
        *(f"Optimizer.{name}" for name in OPTIMIZER_HOOKS if not hasattr(probe, name)),
    )


def warn_if_missing() -> None:
    """Warn, naming them, when this torch lacks some of the private APIs (DSAC calls it as it builds a model)."""
    if lacking := missing():
        warnings.warn(
            f"torch {th.__version__} lacks {', '.join(lacking)}: DSAC takes the public fallbacks (the same numbers, "
            "a slower update); see sb3_dsac/common/torch_private.py",
            stacklevel=3,
        )


def __getattr__(name: str) -> Any:
    if name == "MISSING":  # the name of versions before the check waited for a model
        return missing()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_foreach_lerp_ = getattr(th, "_foreach_lerp_", None)
_foreach_copy_ = getattr(th, "_foreach_copy_", None)
_foreach_add_ = getattr(th, "_foreach_add_", None)
_fused_adam_ = getattr(th, "_fused_adam_", None)
_fused_adamw_ = getattr(th, "_fused_adamw_", None)


def lerp_(targets: Sequence[th.Tensor], sources: Sequence[th.Tensor], weight: float) -> None:
    """``target <- target + weight (source - target)`` for each pair, in place (one kernel launch for all)."""
    if _foreach_lerp_ is not None:
        _foreach_lerp_(targets, sources, weight)
        return
    for target, source in zip(targets, sources, strict=True):
        target.lerp_(source, weight)


def copy_(targets: Sequence[th.Tensor], sources: Sequence[th.Tensor]) -> None:
    """``target <- source`` for each pair, in place."""
    if _foreach_copy_ is not None:
        _foreach_copy_(targets, sources)
        return
    for target, source in zip(targets, sources, strict=True):
        target.copy_(source)


def add_(tensors: Sequence[th.Tensor], value: float) -> None:
    """``tensor <- tensor + value`` for each tensor, in place."""
    if _foreach_add_ is not None:
        _foreach_add_(tensors, value)
        return
    for tensor in tensors:
        tensor.add_(value)


def has_fused_adam() -> bool:
    """Whether torch's fused Adam and AdamW kernels can be called directly; if not, ``optimizer.step()`` runs them."""
    return _fused_adam_ is not None and _fused_adamw_ is not None


def fused_adam_kernel(decoupled_weight_decay: bool) -> Callable[..., Any]:
    """torch's fused kernel of ``Adam`` (or of ``AdamW``, ``decoupled_weight_decay``); see :func:`has_fused_adam`."""
    kernel = _fused_adamw_ if decoupled_weight_decay else _fused_adam_
    if kernel is None:
        raise RuntimeError(f"torch {th.__version__} has no fused Adam kernel to call: check has_fused_adam() first")
    return kernel


def has_step_hooks(optimizer: th.optim.Optimizer) -> bool:
    """
    Whether step hooks would run around ``optimizer.step()`` (its own or global ones); True where
    torch keeps them elsewhere than this module knows, so that ``optimizer.step()`` runs them.
    """
    registries = [getattr(optimizer, name, None) for name in OPTIMIZER_HOOKS]
    registries += [getattr(torch_optimizer, name, None) for name in GLOBAL_HOOKS]
    return any(registry is None or len(registry) > 0 for registry in registries)
