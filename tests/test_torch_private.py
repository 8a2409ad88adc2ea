"""The private torch APIs behind one module: present in this torch, and their public fallbacks step the same."""

import copy
import importlib
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_dsac import DSAC
from sb3_dsac.common import optim, torch_private


def test_this_torch_has_every_private_api_that_sb3_dsac_calls():
    # A torch upgrade that drops one fails here, instead of leaving DSAC on the slower public fallback
    assert torch_private.MISSING == (), (
        f"torch {th.__version__} lacks {torch_private.MISSING}: adapt sb3_dsac/common/torch_private.py"
    )
    assert torch_private.has_fused_adam()


def without_private_apis(monkeypatch: pytest.MonkeyPatch) -> None:
    """Take every public fallback, as on a torch without the private APIs."""
    for name in torch_private.PRIVATE_FUNCTIONS:
        monkeypatch.setattr(torch_private, name, None)
    monkeypatch.setattr(torch_private, "has_step_hooks", lambda optimizer: True)


def trained_copy(model: DSAC) -> DSAC:
    """A copy of ``model`` after 4 updates on the same batches and noise."""
    twin = copy.deepcopy(model)
    twin.set_logger(configure(None, []))
    th.manual_seed(1), np.random.seed(1)
    twin.train(gradient_steps=4, batch_size=32)
    return twin


@pytest.mark.parametrize("critic_type", ["gaussian", "quantile"])
def test_the_public_fallbacks_give_the_same_update(monkeypatch, critic_type):
    model = DSAC("MlpPolicy", "Pendulum-v1", critic_type=critic_type, learning_starts=64, batch_size=32, seed=0,
                 policy_kwargs=dict(net_arch=[32, 32]))  # fmt: skip
    model.learn(64)  # fills the buffer, no update yet
    model.set_logger(configure(None, []))
    th.manual_seed(2), np.random.seed(2)
    model.train(gradient_steps=1, batch_size=32)  # every optimiser has its state: the next steps may go direct
    assert optim.runs_fused_adam_directly(model.critic.optimizer)
    private = trained_copy(model)
    without_private_apis(monkeypatch)
    assert not optim.runs_fused_adam_directly(model.critic.optimizer)
    public = trained_copy(model)
    for name in ("actor", "critic", "critic_target"):
        for a, b in zip(getattr(private, name).parameters(), getattr(public, name).parameters(), strict=True):
            assert th.equal(a, b), name
    assert th.equal(private.log_ent_coef, public.log_ent_coef)
    for name in ("actor", "critic"):
        steps = [state["step"] for state in getattr(public, name).optimizer.state.values()]
        assert all(float(step) == 5 for step in steps), name


def test_the_fallback_lerp_copy_and_add_are_the_private_ones(monkeypatch):
    th.manual_seed(0)
    targets, sources = [th.randn(5, 3), th.randn(7)], [th.randn(5, 3), th.randn(7)]
    expected = [t.clone() for t in targets]
    torch_private.lerp_(expected, sources, 0.3)
    torch_private.add_(expected, 2.0)
    copied = [th.zeros_like(t) for t in targets]
    torch_private.copy_(copied, expected)
    without_private_apis(monkeypatch)
    got = [t.clone() for t in targets]
    torch_private.lerp_(got, sources, 0.3)
    torch_private.add_(got, 2.0)
    copied_public = [th.zeros_like(t) for t in targets]
    torch_private.copy_(copied_public, got)
    assert all(th.equal(a, b) for a, b in zip(expected, got, strict=True))
    assert all(th.equal(a, b) for a, b in zip(copied, copied_public, strict=True))
    with pytest.raises(RuntimeError, match="no fused Adam kernel"):
        torch_private.fused_adam_kernel(decoupled_weight_decay=False)


def test_a_torch_without_a_private_api_warns_when_a_model_is_built(monkeypatch):
    monkeypatch.delattr(th, "_foreach_lerp_")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            reloaded = importlib.reload(torch_private)  # the import itself probes nothing
        assert reloaded._foreach_lerp_ is None
        with pytest.warns(UserWarning, match=r"lacks torch._foreach_lerp_: DSAC takes the public fallbacks"):
            DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
        assert reloaded.MISSING == reloaded.missing() == ("torch._foreach_lerp_",)
    finally:
        monkeypatch.undo()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            importlib.reload(torch_private)
            DSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
    assert torch_private.MISSING == ()


def test_importing_sb3_dsac_leaves_torch_dynamo_to_the_first_optimiser():
    """rl-zoo3's start-up hook imports sb3-dsac for every rl-zoo3 command: that import must not cost seconds."""
    code = "import sys, sb3_dsac, sb3_dsac.zoo; print('torch._dynamo' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False"]
