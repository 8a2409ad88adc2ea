"""Files saved by sb3-dsac 0.1.0 load and behave as they did (``tests/data``, made by that version)."""

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_dsac import DSAC
from sb3_dsac.callbacks import ExponentialAdaptiveAlpha
from sb3_dsac.common.gaussian import DEFAULT_CRITIC_LOSS, gaussian_critic_loss

DATA = Path(__file__).resolve().parent / "data"
EXPECTED = json.loads((DATA / "dsac-0.1.0-expected.json").read_text())
OBS = np.array([[0.3, -0.2, 0.5], [-1.0, 0.0, 0.1]], dtype=np.float32)


# Files of the main branch at e636a5d, before the dual update's switch became a plain attribute
# and the controllers' state a dataclass: the flag was the tensor ``temperature.frozen_flag``
MAIN = "e636a5d"
EXPECTED_MAIN = json.loads((DATA / f"dsac-{MAIN}-expected.json").read_text())


@pytest.mark.parametrize("kind", ["gaussian", "quantile"])
@pytest.mark.parametrize("version", ["0.1.0", MAIN])
def test_a_saved_model_loads_with_its_state(version, kind):
    """Files of version 0.1.0 and of main at e636a5d: predictions, alpha, its switch, the std bar, the update count."""
    expected = (EXPECTED if version == "0.1.0" else EXPECTED_MAIN)[kind]
    model = DSAC.load(DATA / f"dsac-{version}-{kind}.zip")
    actions, _ = model.predict(OBS, deterministic=True)
    np.testing.assert_allclose(actions, expected["actions"], rtol=1e-6)
    assert model.ent_coef_value == pytest.approx(expected["ent_coef"], rel=1e-6)
    assert model.temperature.frozen is expected["frozen"] and model.learns_ent_coef is not expected["frozen"]
    assert model.return_std_bar.tolist() == pytest.approx(expected["std_bar"])
    assert model._n_updates == expected["n_updates"]
    # The optimiser of alpha holds the loaded tensor
    assert model.ent_coef_optimizer.param_groups[0]["params"][0] is model.log_ent_coef
    assert "ent_coef_frozen" not in model.__dict__
    # The files name their widths, not their activation: that of their day, DSAC-T's GELU, named when saved again
    again = io.BytesIO()
    model.save(again)
    again.seek(0)
    for built in (model, DSAC.load(again)):
        assert built.policy.activation_fn is th.nn.GELU
    assert model.policy_kwargs["activation_fn"] is th.nn.GELU


@pytest.mark.parametrize("kind", ["gaussian", "quantile"])
@pytest.mark.parametrize("version", ["0.1.0", MAIN])
def test_a_saved_model_keeps_the_critic_loss_it_trained_with(version, kind):
    """
    The Gaussian critics of both files trained with the paper's loss, the default then (0.1.0's file names no loss);
    a quantile critic's file names the then default, no option of that critic, and loads at today's.
    """
    model = DSAC.load(DATA / f"dsac-{version}-{kind}.zip")
    if kind == "gaussian":
        assert model.critic_loss == "dsac-t" and model.returns.loss_fn is gaussian_critic_loss
    else:
        assert model.critic_loss == DEFAULT_CRITIC_LOSS
    # Saved again, it keeps it
    again = io.BytesIO()
    model.save(again)
    again.seek(0)
    assert DSAC.load(again).critic_loss == model.critic_loss
    if kind == "gaussian":
        # A loss given as a custom object wins over the file's, named in it or not (SB3 replaces named keys only)
        for loss in ("dsac-t", "dsac-t-2025"):
            assert DSAC.load(DATA / f"dsac-{version}-{kind}.zip", custom_objects={"critic_loss": loss}).critic_loss == loss


def test_a_controller_resumes_from_a_version_0_1_0_file(tmp_path):
    model = DSAC.load(DATA / "dsac-0.1.0-gaussian.zip", env=make_vec_env("Pendulum-v1"))
    assert model.alpha_controller_state["epoch"] == EXPECTED["gaussian"]["epoch"]
    controller = ExponentialAdaptiveAlpha(variance_source="reward", epoch_length=100, initial_alpha=0.3)
    model.learn(200, callback=controller, reset_num_timesteps=False)
    assert controller.state["epoch"] > EXPECTED["gaussian"]["epoch"]
    # Saved again by this version, it loads the same
    model.save(tmp_path / "again.zip")
    loaded = DSAC.load(tmp_path / "again.zip")
    assert loaded.ent_coef_value == pytest.approx(model.ent_coef_value) and loaded.temperature.frozen
    with th.no_grad():
        obs, act = th.as_tensor(OBS), th.zeros(2, 1)
        assert th.equal(loaded.critic(obs, act), model.critic(obs, act))


def test_a_controller_resumes_from_a_file_of_main_at_e636a5d(tmp_path):
    expected = EXPECTED_MAIN["gaussian"]
    model = DSAC.load(DATA / f"dsac-{MAIN}-gaussian.zip", env=make_vec_env("Pendulum-v1"))
    assert model.alpha_controller_state["epoch"] == expected["epoch"]
    assert len(model.alpha_controller_state["signal"]) == expected["signal_length"]
    controller = ExponentialAdaptiveAlpha(
        variance_source="reward", epoch_length=50, initial_alpha=0.3, variance_scale="absolute"
    )
    model.learn(100, callback=controller, reset_num_timesteps=False)
    # The same kind resumes: its epochs continue from the saved ones, alpha from the saved alpha
    assert controller.state["epoch"] == expected["epoch"] + 2
    assert len(controller.state["signal"]) == expected["signal_length"] + 100
    model.save(tmp_path / "again.zip")
    loaded = DSAC.load(tmp_path / "again.zip")
    assert loaded.ent_coef_value == pytest.approx(model.ent_coef_value) and loaded.temperature.frozen
    assert loaded.alpha_controller_state["epoch"] == expected["epoch"] + 2
