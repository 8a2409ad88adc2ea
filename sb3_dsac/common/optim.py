"""
Optimiser steps without torch's Python layers, where those layers would only lead to one fused kernel.

An update of DSAC steps three optimisers (critics, actor, alpha). For ``Adam(fused=True)`` on a CPU,
``Optimizer.step`` spends its own time in Python (hooks, profiler scope, ``_init_group``'s
per-parameter checks, grouping the tensors by device and dtype) before it reaches
``torch._fused_adam_``, which does the work.
:func:`optimizer_step` calls the same kernel on the same state with the same arguments, so the result
is bitwise the one of ``optimizer.step()``, and falls back to ``optimizer.step()`` for anything else.
The private torch APIs it needs (the kernel, the hook registries) are reached through
:mod:`sb3_dsac.common.torch_private`; without them it takes ``optimizer.step()`` too.
"""

from typing import Any

import torch as th

from sb3_dsac.common import torch_private

#: The optimiser classes whose fused step :func:`optimizer_step` runs itself (exact types: a subclass may change step)
FUSED_ADAM_TYPES = (th.optim.Adam, th.optim.AdamW)


def runs_fused_adam_directly(optimizer: th.optim.Optimizer) -> bool:
    """
    Whether :func:`optimizer_step` calls the fused kernel itself: a plain ``Adam``/``AdamW`` with
    ``fused=True`` on real parameters of one device, without step hooks, a GradScaler's attributes or
    the ``capturable``/``differentiable`` modes.
    """
    if type(optimizer) not in FUSED_ADAM_TYPES or not torch_private.has_fused_adam():
        return False
    if torch_private.has_step_hooks(optimizer):
        return False
    if getattr(optimizer, "grad_scale", None) is not None or getattr(optimizer, "found_inf", None) is not None:
        return False  # a GradScaler's unscaling
    for group in optimizer.param_groups:
        if not group.get("fused") or group.get("capturable") or group.get("differentiable"):
            return False
        if len({p.device for p in group["params"]}) > 1 or any(p.is_complex() for p in group["params"]):
            return False
    return True


def optimizer_step(optimizer: th.optim.Optimizer) -> None:
    """
    ``optimizer.step()``; for a fused Adam/AdamW (:func:`runs_fused_adam_directly`), its kernel called
    directly on the parameters that have a gradient. The first step of a parameter (no state yet)
    goes through ``optimizer.step()``, which makes the state as torch does.
    """
    if not runs_fused_adam_directly(optimizer):
        optimizer.step()
        return
    groups = []
    for group in optimizer.param_groups:
        params = [p for p in group["params"] if p.grad is not None]
        states = [optimizer.state.get(p) for p in params]
        if not all(states):
            optimizer.step()  # a parameter without state yet: torch makes it (this whole step, once)
            return
        groups.append((group, params, states))
    with th.no_grad():
        _fused_steps(groups)


def _fused_steps(groups: list[tuple[dict[str, Any], list[th.Tensor], list[dict[str, Any]]]]) -> None:
    """The fused kernel on each ``(param group, parameters with a gradient, their states)``, as ``Adam.step``."""
    for group, params, states in groups:
        if not params:
            continue
        steps = [state["step"] for state in states]
        amsgrad = group["amsgrad"]
        kernel = torch_private.fused_adam_kernel(group.get("decoupled_weight_decay", False))
        beta1, beta2 = group["betas"]
        torch_private.add_(steps, 1)
        kernel(
            params,
            [p.grad for p in params],
            [state["exp_avg"] for state in states],
            [state["exp_avg_sq"] for state in states],
            [state["max_exp_avg_sq"] for state in states] if amsgrad else [],
            steps,
            amsgrad=amsgrad,
            lr=group["lr"],
            beta1=float(beta1),
            beta2=float(beta2),
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=group["maximize"],
            grad_scale=None,
            found_inf=None,
        )


def zero_grad(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.zero_grad()`` (``set_to_none=True``) without its profiler scope and grouping, for any optimiser."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None
