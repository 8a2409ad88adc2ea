"""The direct fused Adam step: bitwise torch's, through state dicts, and torch's own step wherever it cannot be."""

import pytest
import torch as th

from sb3_dsac.common.optim import optimizer_step, runs_fused_adam_directly, zero_grad

Pair = tuple[list[th.Tensor], th.optim.Optimizer, list[th.Tensor], th.optim.Optimizer]


def make_pair(optimizer_class: type[th.optim.Optimizer], **kwargs) -> Pair:
    """Two copies of the same parameters, each with its own optimiser of ``optimizer_class``."""
    th.manual_seed(0)
    params = [th.randn(7, 5, requires_grad=True), th.randn(5, requires_grad=True), th.randn(3, requires_grad=True)]
    twins = [p.detach().clone().requires_grad_(True) for p in params]
    return params, optimizer_class(params, **kwargs), twins, optimizer_class(twins, **kwargs)


def set_grads(params: list[th.Tensor], twins: list[th.Tensor], step: int) -> None:
    generator = th.Generator().manual_seed(step)
    for index, (p, q) in enumerate(zip(params, twins, strict=True)):
        if index == 2 and step % 3 == 1:
            p.grad = q.grad = None  # a parameter without a gradient at some steps: skipped by both
            continue
        grad = th.randn(p.shape, generator=generator)
        p.grad, q.grad = grad.clone(), grad.clone()


@pytest.mark.parametrize(
    "optimizer_class, kwargs",
    [
        (th.optim.Adam, dict(lr=1e-2, fused=True)),
        (th.optim.Adam, dict(lr=3e-3, betas=(0.8, 0.95), eps=1e-6, weight_decay=0.1, amsgrad=True, fused=True)),
        (th.optim.Adam, dict(lr=1e-2, maximize=True, fused=True)),
        (th.optim.AdamW, dict(lr=1e-2, weight_decay=0.3, fused=True)),
    ],
)
def test_the_direct_step_is_bitwise_torchs_fused_step_and_keeps_its_state(optimizer_class, kwargs):
    params, reference, twins, direct = make_pair(optimizer_class, **kwargs)
    assert runs_fused_adam_directly(direct)
    for step in range(12):
        set_grads(params, twins, step)
        reference.step()
        optimizer_step(direct)
        if step == 5:  # a learning-rate schedule's write, as SB3's _update_learning_rate does
            for optimizer in (reference, direct):
                optimizer.param_groups[0]["lr"] = kwargs["lr"] / 2
    for p, q in zip(params, twins, strict=True):
        assert th.equal(p, q)
    expected, got = reference.state_dict(), direct.state_dict()
    assert expected["param_groups"] == got["param_groups"]
    for index in expected["state"]:
        assert expected["state"][index].keys() == got["state"][index].keys()
        for key, value in expected["state"][index].items():
            assert th.equal(value, got["state"][index][key]), (index, key)
    assert float(got["state"][2]["step"]) == 8  # the third parameter had no gradient at 4 of the 12 steps


def test_the_direct_step_continues_from_a_loaded_state_dict():
    params, reference, twins, direct = make_pair(th.optim.Adam, lr=1e-2, fused=True)
    for step in range(4):
        set_grads(params, twins, step)
        reference.step()
        optimizer_step(direct)
    saved = direct.state_dict()
    fresh = th.optim.Adam(twins, lr=1e-2, fused=True)
    fresh.load_state_dict(saved)  # new state tensors, as DSAC.load makes them
    for step in range(4, 8):
        set_grads(params, twins, step)
        reference.step()
        optimizer_step(fresh)
    for p, q in zip(params, twins, strict=True):
        assert th.equal(p, q)


@pytest.mark.parametrize(
    "make",
    [
        lambda params: th.optim.Adam(params, lr=1e-2),  # not fused: foreach
        lambda params: th.optim.SGD(params, lr=1e-2, momentum=0.9),
        lambda params: type("MyAdam", (th.optim.Adam,), {})(params, lr=1e-2, fused=True),  # a subclass may change step
    ],
)
def test_other_optimisers_take_their_own_step(make):
    params = [th.randn(4, requires_grad=True)]
    twins = [params[0].detach().clone().requires_grad_(True)]
    reference, other = make(params), make(twins)
    assert not runs_fused_adam_directly(other)
    for step in range(3):
        set_grads(params, twins, step)
        reference.step()
        optimizer_step(other)
    assert th.equal(params[0], twins[0])


def test_step_hooks_still_run():
    params = [th.randn(4, requires_grad=True)]
    optimizer = th.optim.Adam(params, lr=1e-2, fused=True)
    calls = []
    optimizer.register_step_post_hook(lambda *_: calls.append(1))
    assert not runs_fused_adam_directly(optimizer)
    params[0].grad = th.ones(4)
    optimizer_step(optimizer)
    optimizer_step(optimizer)
    assert calls == [1, 1]


def test_zero_grad_frees_every_gradient():
    params, optimizer, _, _ = make_pair(th.optim.Adam, lr=1e-2, fused=True)
    for p in params:
        p.grad = th.ones_like(p)
    zero_grad(optimizer)
    assert all(p.grad is None for p in params)
