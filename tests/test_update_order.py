"""``update_order="reference"``: DSAC-T's order within an update, with the critics' shared first product."""

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure
from torch import nn

from sb3_dsac import DSAC
from sb3_dsac.common.torch_layers import BatchedMLP


def test_forward_branches_is_the_forward_of_each_concatenated_input():
    th.manual_seed(0)
    net = BatchedMLP(2, 5 + 3, 4, [16, 16], nn.ReLU)
    shared, first, second = th.randn(7, 5), th.randn(7, 3), th.randn(7, 3)
    out_first, out_second = net.forward_branches(shared, (first, second))
    assert out_first.shape == (7, 2, 4)
    assert th.allclose(out_first, net(shared, first), atol=1e-6)
    assert th.allclose(out_second, net(shared, second), atol=1e-6)
    with pytest.raises(ValueError, match="inputs have 9 features in all, the layer expects 8"):
        net.forward_branches(shared, (th.randn(7, 4),))


def _pair(**kwargs):
    """The same model (weights, buffer) in SB3's order and in the reference order."""
    settings = dict(learning_starts=300, batch_size=64, seed=0, critic_type="quantile", n_quantiles=5, **kwargs)
    sb3 = DSAC("MlpPolicy", "Pendulum-v1", **settings)
    sb3.learn(300)  # fills the buffer, no update yet
    reference = DSAC("MlpPolicy", "Pendulum-v1", update_order="reference", **settings)
    reference.set_parameters(sb3.get_parameters())
    reference.replay_buffer = copy.deepcopy(sb3.replay_buffer)
    reference.set_logger(configure(None, []))
    return sb3, reference


def _train_once(model):
    th.manual_seed(1), np.random.seed(1)
    model.train(gradient_steps=1, batch_size=64)


def _flat(module):
    return th.cat([p.detach().flatten() for p in module.parameters()])


def test_the_reference_order_steps_the_same_critics_and_its_actor_reads_them_before_their_step():
    # The quantile critic draws no noise in its loss, so both orders draw the same noise in the same order
    sb3, reference = _pair()
    pre_step = copy.deepcopy(sb3)  # the critics before any step
    _train_once(sb3)
    _train_once(reference)
    # The critics' step does not depend on the order (nor get anything from the actor loss)
    assert th.allclose(_flat(reference.critic), _flat(sb3.critic), atol=1e-6)
    assert th.allclose(_flat(reference.critic_target), _flat(sb3.critic_target), atol=1e-6)
    # The actor's does: SB3's order reads the stepped critics, the reference's the critics before the step
    assert not th.allclose(_flat(reference.actor), _flat(sb3.actor), atol=1e-6)
    th.manual_seed(1), np.random.seed(1)
    batch = pre_step._as_float32(pre_step.replay_buffer.sample(64))
    pre_step._soft_td_target(batch, pre_step.temperature.tensor())  # draws the target's noise, as the update does
    pre_step._actor_step(batch.observations, pre_step.temperature.tensor())
    assert th.allclose(_flat(reference.actor), _flat(pre_step.actor), atol=1e-6)
    assert th.allclose(reference.log_ent_coef, pre_step.log_ent_coef)


def test_with_a_policy_delay_only_the_actor_updates_take_the_joint_step():
    sb3, reference = _pair(policy_delay=2)
    # A critic-only update in each order: SB3's first (its actor steps at 2, 4, ...), the reference's
    # second (its actor steps at 1, 3, ...)
    sb3._n_updates, reference._n_updates = 0, 1
    _train_once(sb3)
    _train_once(reference)
    for name in ("critic", "actor", "critic_target"):
        assert th.equal(_flat(getattr(reference, name)), _flat(getattr(sb3, name))), name


@pytest.mark.parametrize(("update_order", "actor_updates"), [("sb3", [2, 4, 6]), ("reference", [1, 3, 5])])
def test_which_updates_step_the_actor_with_a_policy_delay(silent_logger, update_order, actor_updates):
    # dsac_v2.py steps the actor when iteration % delay_update == 0, its iteration counting from 0:
    # its first update steps the actor. SB3's order keeps DSAC's _n_updates % policy_delay == 0.
    model = DSAC("MlpPolicy", "Pendulum-v1", policy_delay=2, update_order=update_order, learning_starts=64, batch_size=32,
                 policy_kwargs=dict(net_arch=[16]), seed=0)  # fmt: skip
    model.set_logger(silent_logger)
    model.learn(64)  # fills the buffer, no update yet
    stepped = []
    for update in range(1, 7):
        actor, target, alpha = _flat(model.actor).clone(), _flat(model.critic_target).clone(), model.ent_coef_value
        model.train(gradient_steps=1, batch_size=32)
        assert model._n_updates == update
        if not th.equal(actor, _flat(model.actor)):
            stepped.append(update)
            assert not th.equal(target, _flat(model.critic_target)) and model.ent_coef_value != alpha
        else:
            assert th.equal(target, _flat(model.critic_target)) and model.ent_coef_value == alpha
    assert stepped == actor_updates


@pytest.mark.parametrize("critic_type", ["gaussian", "quantile"])
def test_the_reference_order_learns_saves_and_loads(tmp_path, critic_type):
    model = DSAC("MlpPolicy", "Pendulum-v1", update_order="reference", critic_type=critic_type, learning_starts=50,
                 batch_size=32, seed=0)  # fmt: skip
    model.learn(150)
    assert model._n_updates == 100 and np.isfinite(model.logger.name_to_value["train/actor_loss"])
    model.save(tmp_path / "model")
    assert DSAC.load(tmp_path / "model").update_order == "reference"
    assert DSAC("MlpPolicy", "Pendulum-v1").update_order == "sb3"
