"""The paper's alpha controllers: their rules, the signal, and their effect on real runs."""

import inspect
import math
import pickle
import warnings

import numpy as np
import pytest
import torch as th
from sb3_contrib import TQC
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_dsac import DSAC
from sb3_dsac.callbacks import (
    BASE_PARAMS,
    STATE_ATTRIBUTE,
    AlphaController,
    ControllerState,
    ExponentialAdaptiveAlpha,
    ExponentialDecayAlpha,
    LinearAdaptiveAlpha,
    LinearDecayAlpha,
    MultiplicativeAlpha,
    population_variance,
)

SMALL = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0)


def run_rule(controller, alpha0: float, variances: list[float]) -> list[float]:
    alphas, alpha = [], alpha0
    for epoch, variance in enumerate(variances, start=1):
        alpha = controller.step(alpha, variance, epoch)
        alphas.append(alpha)
    return alphas


def test_population_variance_is_eq_21():
    window = [1.0, 2.0, 4.0, 7.0]
    mean = 3.5
    expected = ((1 - mean) ** 2 + (2 - mean) ** 2 + (4 - mean) ** 2 + (7 - mean) ** 2) / 4
    assert population_variance(window) == pytest.approx(expected)
    assert population_variance(window) == pytest.approx(5.25)
    assert math.isnan(population_variance([1.0]))


def test_linear_decay_subtracts_gamma_and_clamps():
    controller = LinearDecayAlpha(gamma_decay=0.3, alpha_min=0.05, alpha_max=1.0)
    assert run_rule(controller, 1.0, [9.0, 0.0, 0.2, 0.2]) == pytest.approx([0.7, 0.4, 0.1, 0.05])


def test_exponential_decay_is_alpha0_exp_minus_lambda_i_by_default():
    # The paper's prose (sec. 2.2): alpha_0 exp(-k t)
    controller = ExponentialDecayAlpha(decay_rate=0.1, alpha_min=1e-3, alpha_max=1.0)
    assert run_rule(controller, 0.8, [0.0, 5.0, 0.2]) == pytest.approx([0.8 * math.exp(-0.1 * i) for i in (1, 2, 3)])
    assert run_rule(controller, 0.5, [0.0])[0] == pytest.approx(0.8 * math.exp(-0.1))  # alpha_0 stays the first one


def test_exponential_decay_compounding_form_is_eq_18_as_printed():
    controller = ExponentialDecayAlpha(decay_rate=0.1, form="compounding", alpha_min=1e-3, alpha_max=1.0)
    expected, alpha = [], 0.8
    for i in (1, 2, 3):
        alpha *= math.exp(-0.1 * i)
        expected.append(alpha)
    assert run_rule(controller, 0.8, [0.0, 5.0, 0.2]) == pytest.approx(expected)
    assert expected[-1] == pytest.approx(0.8 * math.exp(-0.6))  # alpha_0 exp(-lambda i (i + 1) / 2)


def test_linear_adaptive_moves_by_beta_times_the_band_error():
    controller = LinearAdaptiveAlpha(beta=0.5, v_low=0.05, v_high=0.5, alpha_min=0.01, alpha_max=0.3)
    variances = [0.01, 0.2, 0.9, 0.05, 0.5, 10.0, 0.0]
    expected = [
        0.2 + 0.5 * 0.04,  # below the band: up
        0.22,  # inside: unchanged
        0.22 - 0.5 * 0.4,  # above: down
        0.02,  # on the lower edge: inside
        0.02,  # on the upper edge: inside
        0.01,  # far above: clamped at alpha_min
        0.01 + 0.5 * 0.05,
    ]
    assert run_rule(controller, 0.2, variances) == pytest.approx(expected)
    # and alpha_max clamps from above
    assert controller.step(0.29, -100.0, 1) == pytest.approx(0.3)


def test_exponential_adaptive_multiplies_by_exp_of_the_band_error():
    controller = ExponentialAdaptiveAlpha(beta=2.0, v_low=0.1, v_high=1.0, alpha_min=1e-3, alpha_max=0.5)
    variances = [0.0, 0.5, 3.0, 0.1, -1.0]
    a1 = 0.2 * math.exp(2.0 * 0.1)
    a3 = a1 * math.exp(-2.0 * 2.0)
    expected = [a1, a1, a3, a3, min(a3 * math.exp(2.0 * 1.1), 0.5)]
    assert run_rule(controller, 0.2, variances) == pytest.approx(expected)
    assert controller.step(0.4, -10.0, 1) == 0.5


def test_multiplicative_is_algorithm_1():
    controller = MultiplicativeAlpha(beta_decay=0.5, beta_inc=1.5, v_low=0.05, v_high=0.5, alpha_min=0.02, alpha_max=1.0)
    variances = [0.6, 0.6, 0.3, 0.01, 0.6, 0.6, 0.6, 0.6]
    expected = [0.1, 0.05, 0.05, 0.075, 0.0375, 0.02, 0.02, 0.02]
    assert run_rule(controller, 0.2, variances) == pytest.approx(expected)


class AlphaUsedRecorder(BaseCallback):
    """Before the controller moves alpha, note the alpha the last update logged and the controller's."""

    def __init__(self, controller):
        super().__init__()
        self.controller = controller
        self.pairs: list[tuple[float, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        used = self.model.logger.name_to_value.get("train/ent_coef")
        if used is not None and self.model._n_updates > 0:
            self.pairs.append((used, self.controller.state["alpha"]))


def test_the_update_uses_the_alpha_the_controller_set():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(beta=0.002, v_low=20.0, v_high=1e4, epoch_length=20, initial_alpha=0.01, alpha_max=2.0,
                                     variance_scale="absolute")  # fmt: skip
    recorder = AlphaUsedRecorder(controller)
    model.learn(600, callback=CallbackList([recorder, controller]))
    # Epochs start with learning (learning_starts=50): one every 20 steps from there
    assert controller.state["epoch"] == (600 - 50) // 20
    used, set_by_controller = np.array(recorder.pairs).T
    assert len(used) > 400
    np.testing.assert_allclose(used, set_by_controller, rtol=1e-6)
    # V (the predicted return variance) is below the band every epoch: alpha rose step by step
    assert len(np.unique(np.round(used, 6))) >= 27
    assert np.all(np.diff(used) >= 0) and used[-1] > 0.2
    assert not model.learns_ent_coef


def policy_entropy(model: DSAC) -> float:
    obs = th.as_tensor(model.replay_buffer.observations[: model.replay_buffer.size(), 0])
    with th.no_grad():
        _, log_prob = model.actor.action_log_prob(obs)
    return float(-log_prob.mean())


def test_a_controller_that_drives_alpha_high_gives_more_entropy_than_one_that_drives_it_low():
    entropies = {}
    for name, band in {"high": dict(v_low=1e3, v_high=1e4), "low": dict(v_low=0.0, v_high=1e-9)}.items():
        model = DSAC("MlpPolicy", "Pendulum-v1", learning_rate=1e-3, **SMALL)
        controller = MultiplicativeAlpha(beta_decay=0.5, beta_inc=2.0, epoch_length=50, initial_alpha=0.1, alpha_min=1e-4,
                                         variance_scale="absolute", **band)  # fmt: skip
        with pytest.warns(UserWarning, match="alpha has been at alpha_m"):  # it sits at a clamp on purpose
            model.learn(1500, callback=controller)
        entropies[name] = policy_entropy(model)
        assert model.ent_coef_value == pytest.approx(1.0 if name == "high" else 1e-4)
    assert entropies["high"] > entropies["low"] + 0.5, entropies


def test_logged_keys_at_each_epoch():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(
        beta=0.1, epoch_length=100, variance_source="critic_loss", window=50, variance_scale="absolute"
    )
    model.learn(350, callback=controller)
    logged = model.logger.name_to_value
    assert logged["adapt/epoch"] == controller.state["epoch"] == 3
    assert logged["adapt/alpha"] == pytest.approx(model.ent_coef_value)
    assert (
        logged["adapt/variance"]
        == logged["adapt/variance_raw"]
        == pytest.approx(population_variance(controller.state["signal"]))
    )
    assert logged["adapt/in_band"] == float(controller.v_low <= logged["adapt/variance"] <= controller.v_high)
    assert logged["adapt/in_band_fraction"] == pytest.approx(controller.state["epochs_in_band"] / 3)
    alpha = logged["adapt/alpha"]
    assert logged["adapt/at_clamp"] == float(
        np.isclose(alpha, controller.alpha_min) or np.isclose(alpha, controller.alpha_max)
    )


def test_episode_cadence_adjusts_once_per_episode():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearDecayAlpha(gamma_decay=0.01, epoch_length="episode", variance_source="reward", initial_alpha=0.5)
    model.learn(1000, callback=controller)  # Pendulum episodes last 200 steps
    assert controller.state["epoch"] == 5
    assert model.ent_coef_value == pytest.approx(0.45)


def test_reward_signal_is_scaled_by_reward_scale():
    model = DSAC("MlpPolicy", "Pendulum-v1", reward_scale=0.2, **SMALL)
    controller = LinearDecayAlpha(
        gamma_decay=0.0, variance_source="reward", window=100, epoch_length=100, adjust_during_warmup=True
    )
    model.learn(100, callback=controller)
    raw = model.replay_buffer.rewards[:100, 0]
    np.testing.assert_allclose(list(controller.state["signal"]), 0.2 * raw, rtol=1e-5)
    assert controller.state["variance"] == pytest.approx(population_variance(0.2 * raw), rel=1e-5)


def test_save_mid_run_and_resume_with_a_fresh_controller(tmp_path):
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = ExponentialDecayAlpha(decay_rate=0.05, epoch_length=50, variance_source="reward", initial_alpha=0.5)
    model.learn(300, callback=controller)
    assert controller.state["epoch"] == 5  # at 100, 150, ..., 300: epochs start with learning (50)
    assert model.ent_coef_value == pytest.approx(0.5 * math.exp(-0.05 * 5))
    signal = list(controller.state["signal"])
    model.save(tmp_path / "model.zip")

    loaded = DSAC.load(tmp_path / "model.zip", env=model.get_env())
    fresh = ExponentialDecayAlpha(decay_rate=0.05, epoch_length=50, variance_source="reward", initial_alpha=0.5)
    loaded.learn(100, callback=fresh, reset_num_timesteps=False)
    assert fresh.state["epoch"] == 7
    assert loaded.ent_coef_value == pytest.approx(0.5 * math.exp(-0.05 * 7))  # alpha_0 of the first run
    assert list(fresh.state["signal"])[: len(signal)] == signal
    # A controller of another kind starts afresh from its own initial alpha
    other = LinearDecayAlpha(gamma_decay=0.0, epoch_length=50, variance_source="reward", initial_alpha=0.3)
    loaded.learn(50, callback=other, reset_num_timesteps=False)
    assert other.state["epoch"] == 1 and loaded.ent_coef_value == pytest.approx(0.3)


def test_on_training_end_twice_is_harmless():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearDecayAlpha(gamma_decay=0.01, epoch_length=50, variance_source="reward", initial_alpha=0.5)
    model.learn(100, callback=controller)
    state = dict(controller.state)
    controller.on_training_end()
    controller.on_training_end()
    assert controller.state == state and getattr(model, STATE_ATTRIBUTE) is controller.state


@pytest.mark.parametrize("algo", [SAC, TQC])
@pytest.mark.parametrize("ent_coef", ["auto", 0.3])
def test_the_reward_controller_drives_sac_and_tqc(tmp_path, algo, ent_coef):
    kwargs = dict(SMALL, policy_kwargs=dict(net_arch=[32, 32], **({"n_quantiles": 5} if algo is TQC else {})))
    model = algo("MlpPolicy", "Pendulum-v1", ent_coef=ent_coef, **kwargs)
    controller = LinearDecayAlpha(gamma_decay=0.02, epoch_length=50, variance_source="reward", initial_alpha=0.2)
    model.learn(300, callback=controller)
    assert controller.state["epoch"] == 5
    assert model.logger.name_to_value["train/ent_coef"] == pytest.approx(0.2 - 5 * 0.02)
    # Still loadable, alpha kept
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip")
    if ent_coef == "auto":
        assert loaded.log_ent_coef.exp().item() == pytest.approx(0.1)
    else:
        assert loaded.ent_coef_tensor.item() == pytest.approx(0.1)


def test_a_decay_runs_on_sac_with_its_default_signal():
    """A decay never reads V: on SAC (no predicted return) it decays as on DSAC, logging V as nan."""
    model = SAC("MlpPolicy", "Pendulum-v1", ent_coef=0.3, **SMALL)
    controller = ExponentialDecayAlpha(decay_rate=0.1, epoch_length=50, initial_alpha=0.2)
    assert controller.variance_source == "return"
    model.learn(300, callback=controller)
    assert controller.state["epoch"] == 5 and len(controller.state["signal"]) == 0
    assert model.ent_coef_tensor.item() == pytest.approx(0.2 * np.exp(-0.1 * 5))
    assert np.isnan(model.logger.name_to_value["adapt/variance"])


def test_the_critic_loss_controller_reads_sac_losses():
    model = SAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(beta=0.1, epoch_length=50, variance_source="critic_loss", window=20)
    model.learn(200, callback=controller)
    assert len(controller.state["signal"]) == 20
    assert controller.state["epoch"] >= 2


def test_the_critic_loss_controller_keeps_sac_losses_across_logger_dumps():
    """SAC records one critic loss per train(); a dump inside the next rollout (log_interval=1) must not lose it."""
    model = SAC("MlpPolicy", "Pendulum-v1", **SMALL)  # one env step, then one train(), per loop; 200-step episodes
    controller = LinearAdaptiveAlpha(beta=0.1, epoch_length=10_000, variance_source="critic_loss", window=1_000)
    model.learn(450, callback=controller, log_interval=1)  # dumps at the episode ends, steps 200 and 400
    assert model._n_updates == 400  # train() after steps 51-450; the last one's loss has no rollout after it
    assert len(controller.state["signal"]) == 399


def test_two_controllers_in_one_run_are_refused():
    model = DSAC("MlpPolicy", "Pendulum-v1", alpha_controller=dict(kind="linear_adaptive", beta=0.3), **SMALL)
    with pytest.raises(ValueError, match="two alpha controllers would drive alpha in one run"):
        model.learn(10, callback=CallbackList([ExponentialAdaptiveAlpha(variance_source="reward")]))


def test_the_relative_scale_divides_v_by_its_value_at_the_first_epoch_after_learning_starts():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(beta=0.1, variance_source="reward", window=100, epoch_length=100, initial_alpha=0.2,
                                     variance_scale="relative")  # fmt: skip
    model.learn(350, callback=controller)  # epochs at 150 (the reference), 250, 350
    rewards = model.replay_buffer.rewards[:350, 0].astype(np.float64)
    reference = population_variance(rewards[50:150])
    assert controller.state["reference"] == pytest.approx(reference, rel=1e-6)
    assert controller.state["epoch"] == 2
    assert controller.state["variance"] == pytest.approx(population_variance(rewards[250:350]) / reference, rel=1e-6)
    logged = model.logger.name_to_value
    assert logged["adapt/variance_raw"] == pytest.approx(population_variance(rewards[250:350]), rel=1e-6)
    assert logged["adapt/variance"] == pytest.approx(logged["adapt/variance_raw"] / reference, rel=1e-6)


def test_the_peak_scale_divides_v_by_its_largest_value_so_far():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(beta=0.1, variance_source="reward", window=100, epoch_length=100, initial_alpha=0.2,
                                     variance_scale="peak")  # fmt: skip
    model.learn(350, callback=controller)  # epochs at 150, 250, 350: none spent measuring
    rewards = model.replay_buffer.rewards[:350, 0].astype(np.float64)
    raws = [population_variance(rewards[end - 100 : end]) for end in (150, 250, 350)]
    assert controller.state["epoch"] == 3
    assert controller.state["reference"] == pytest.approx(max(raws), rel=1e-6)
    assert controller.state["variance"] == pytest.approx(raws[-1] / max(raws), rel=1e-6)
    assert model.logger.name_to_value["adapt/variance_reference"] == pytest.approx(max(raws), rel=1e-6)
    # V <= 1 at every epoch; the first epoch is its own peak, so it reads 1 and lowers alpha (above the band)
    assert 0.0 < controller.state["variance"] <= 1.0


def test_the_mean_square_scale_divides_the_reward_variance_by_the_window_mean_square():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearAdaptiveAlpha(beta=0.1, variance_source="reward", window=100, epoch_length=100, initial_alpha=0.2,
                                     variance_scale="mean_square")  # fmt: skip
    model.learn(350, callback=controller)  # epochs at 150, 250, 350: no reference epoch
    assert controller.state["epoch"] == 3 and controller.state["reference"] is None
    rewards = model.replay_buffer.rewards[250:350, 0].astype(np.float64)
    expected = rewards.var() / np.mean(rewards**2)
    assert 0.0 < expected < 1.0
    assert controller.state["variance"] == pytest.approx(expected, rel=1e-6)
    assert model.logger.name_to_value["adapt/variance_raw"] == pytest.approx(rewards.var(), rel=1e-6)


def test_the_mean_square_scale_of_the_return_is_sigma2_over_the_predicted_second_moment():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = ExponentialAdaptiveAlpha(beta=0.1, variance_source="return", window=100, epoch_length=100,
                                          variance_scale="mean_square")  # fmt: skip
    model.learn(350, callback=controller)
    # The epoch at 350 read the 100 updates before the last train() call (one update)
    sigma2 = np.array(model.update_stats.return_variance)[-101:-1]
    mu = np.array(model.update_stats.q_mean)[-101:-1]
    expected = sigma2.mean() / (sigma2.mean() + mu.mean() ** 2)
    assert controller.state["variance"] == pytest.approx(expected, rel=1e-6)
    assert list(controller.state["return_mean"]) == pytest.approx(mu.tolist())


def test_no_adjustment_before_learning_starts_unless_asked():
    alphas = {}
    for during_warmup in (False, True):
        model = DSAC("MlpPolicy", "Pendulum-v1", **dict(SMALL, learning_starts=400))
        controller = LinearDecayAlpha(gamma_decay=0.01, epoch_length=100, variance_source="reward", initial_alpha=0.5,
                                      adjust_during_warmup=during_warmup)  # fmt: skip
        model.learn(400, callback=controller)  # the model has not trained yet
        alphas[during_warmup] = (controller.state["epoch"], model.ent_coef_value)
    assert alphas[False] == (0, pytest.approx(0.5))
    assert alphas[True] == (4, pytest.approx(0.46))  # epochs at 100, 200, 300, 400


def test_a_controller_at_a_clamp_for_k_epochs_warns_once_and_logs_it():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearDecayAlpha(gamma_decay=0.2, epoch_length=20, variance_source="reward", initial_alpha=0.5, alpha_min=0.1,
                                  clamp_warning_epochs=4)  # fmt: skip
    with pytest.warns(UserWarning, match=r"LinearDecayAlpha: alpha has been at alpha_min=0.1 for 4 epochs") as caught:
        model.learn(330, callback=controller)  # epochs at 70, 90, ...: alpha 0.3, 0.1, 0.1, ...
    assert len([w for w in caught if "alpha has been at" in str(w.message)]) == 1
    assert controller.state["epochs_at_clamp"] == controller.state["epoch"] - 1 >= 10
    assert model.logger.name_to_value["adapt/at_clamp"] == 1.0


@pytest.mark.parametrize("rule", [LinearAdaptiveAlpha, ExponentialAdaptiveAlpha, MultiplicativeAlpha])
def test_return_source_needs_a_distributional_critic(rule):
    model = SAC("MlpPolicy", "Pendulum-v1", **SMALL)
    with pytest.raises(ValueError, match="variance_source='return' needs a distributional critic"):
        model.learn(10, callback=rule(variance_source="return"))


BAD_PARAMETERS = [
    (LinearAdaptiveAlpha, dict(v_low=0.5, v_high=0.5), "v_low must be < v_high"),
    (ExponentialAdaptiveAlpha, dict(v_low=1.0, v_high=0.5), "v_low must be < v_high"),
    (LinearAdaptiveAlpha, dict(beta=-0.1), "beta must be a finite float >= 0"),
    (ExponentialAdaptiveAlpha, dict(beta=-1.0), "beta must be a finite float >= 0"),
    (MultiplicativeAlpha, dict(beta_decay=0.0), r"beta_decay must be in \(0, 1\]"),
    (MultiplicativeAlpha, dict(beta_decay=1.5), r"beta_decay must be in \(0, 1\]"),
    (MultiplicativeAlpha, dict(beta_inc=0.9), "beta_inc must be >= 1"),
    (LinearDecayAlpha, dict(alpha_min=0.5, alpha_max=0.1), "alpha_min must be <= alpha_max"),
    (LinearDecayAlpha, dict(alpha_min=0.0), "alpha_min must be a finite float > 0"),
    (LinearDecayAlpha, dict(window=1), "window must be an integer >= 2"),
    (
        LinearDecayAlpha,
        dict(variance_source="advantage"),
        r"variance_source must be one of \('return', 'reward', 'critic_loss'\)",
    ),
    (LinearDecayAlpha, dict(epoch_length=0), "epoch_length must be an integer >= 1"),
    (LinearDecayAlpha, dict(epoch_length="rollout"), "epoch_length must be an integer >= 1"),
    (LinearDecayAlpha, dict(gamma_decay=-0.1), "gamma_decay must be a finite float >= 0"),
    (ExponentialDecayAlpha, dict(decay_rate=-1.0), "decay_rate must be a finite float >= 0"),
    (LinearDecayAlpha, dict(initial_alpha=-1.0), "initial_alpha must be a finite float > 0"),
    (LinearDecayAlpha, dict(initial_alpha=5.0), r"initial_alpha must be in \[alpha_min, alpha_max\] = \[0.0001, 1.0\]"),
    (ExponentialAdaptiveAlpha, dict(initial_alpha=1e-5), r"initial_alpha must be in \[alpha_min, alpha_max\]"),
    (LinearAdaptiveAlpha, dict(v_low=-0.1), r"v_low must be >= 0 \(V is a variance\)"),
    (MultiplicativeAlpha, dict(variance_scale="peak", v_low=1.0, v_high=2.0), "v_low must be < 1 with variance_scale='peak'"),
    (
        LinearAdaptiveAlpha,
        dict(variance_scale="log"),
        r"variance_scale must be one of \('relative', 'peak', 'mean_square', 'absolute'\)",
    ),
    (LinearAdaptiveAlpha, dict(adjust_during_warmup=1), "adjust_during_warmup must be True or False"),
    (LinearAdaptiveAlpha, dict(clamp_warning_epochs=0), "clamp_warning_epochs must be an integer >= 1"),
    (ExponentialDecayAlpha, dict(form="cosine"), r"form must be one of \('plain', 'compounding'\)"),
]


@pytest.mark.parametrize(("cls", "kwargs", "message"), BAD_PARAMETERS)
def test_bad_parameters_raise_naming_them(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


def test_a_controller_inside_the_band_at_alpha_max_does_not_warn():
    # ent_coef="auto" starts alpha at 1.0, the default alpha_max; V stays in the band, so the rule leaves
    # alpha there: that is the rule working, not a controller stuck at its clamp
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = ExponentialAdaptiveAlpha(variance_source="reward", epoch_length=20, variance_scale="absolute", v_low=0.0,
                                          v_high=1e6, clamp_warning_epochs=3)  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(300, callback=controller)
    assert [str(w.message) for w in caught if "alpha has been at" in str(w.message)] == []
    assert controller.state["epoch"] == controller.state["epochs_in_band"] == (300 - 50) // 20
    assert controller.state["epochs_at_clamp"] == 0 and model.ent_coef_value == pytest.approx(1.0)
    assert model.logger.name_to_value["adapt/at_clamp"] == 1.0  # it sits at the clamp, and says so


def test_a_controller_pushed_against_alpha_max_warns():
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = ExponentialAdaptiveAlpha(variance_source="reward", epoch_length=20, variance_scale="absolute", v_low=1e5,
                                          v_high=1e6, clamp_warning_epochs=3)  # fmt: skip
    with pytest.warns(UserWarning, match=r"alpha has been at alpha_max=1 for 3 epochs, the rule pushing it there"):
        model.learn(300, callback=controller)


@pytest.mark.parametrize("algo", [SAC, TQC])
def test_the_relative_scale_holds_alpha_through_its_reference_epoch_on_sac_and_tqc(algo):
    # SAC / TQC with ent_coef="auto" run their own dual step in every train(): the controller sets
    # alpha before each one, the reference epoch's included
    kwargs = dict(SMALL, policy_kwargs=dict(net_arch=[32, 32], **({"n_quantiles": 5} if algo is TQC else {})))
    model = algo("MlpPolicy", "Pendulum-v1", ent_coef="auto", **kwargs)
    controller = LinearAdaptiveAlpha(beta=0.1, variance_source="reward", window=50, epoch_length=50, initial_alpha=0.2,
                                     variance_scale="relative")  # fmt: skip
    recorder = AlphaUsedRecorder(controller)
    model.learn(300, callback=CallbackList([recorder, controller]))
    assert controller.state["reference"] is not None and controller.state["epoch"] == 4  # epochs at 150, ..., 300
    used, set_by_controller = np.array(recorder.pairs).T
    assert len(used) == 300 - 50 - 1
    np.testing.assert_allclose(used, set_by_controller, rtol=1e-6)


def test_the_state_is_typed_reads_as_the_dict_files_keep_and_pickles_as_that_dict(tmp_path):
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    controller = LinearDecayAlpha(gamma_decay=0.01, epoch_length=50, variance_source="reward", initial_alpha=0.5, window=30)
    model.learn(150, callback=controller)
    state = controller.state
    assert isinstance(state, ControllerState) and state.epoch == state["epoch"] == 2
    assert set(dict(state)) == set(ControllerState.__dataclass_fields__) and state.config["gamma_decay"] == 0.01
    assert type(pickle.loads(pickle.dumps(state))) is dict
    model.save(tmp_path / "model.zip")
    loaded = DSAC.load(tmp_path / "model.zip")
    assert type(loaded.alpha_controller_state) is dict and loaded.alpha_controller_state == dict(state)
    resumed = ControllerState.from_saved(loaded.alpha_controller_state, window=10)
    assert list(resumed.signal) == list(state.signal)[-10:] and resumed.signal.maxlen == 10


def test_the_parameter_lists_are_the_signatures():
    assert set(BASE_PARAMS) == set(inspect.signature(AlphaController.__init__).parameters) - {"self", "verbose"}
    assert MultiplicativeAlpha.rule_params == ("beta_decay", "beta_inc")
    assert ExponentialDecayAlpha(decay_rate=0.2).config == {
        **{name: getattr(ExponentialDecayAlpha(), name) for name in BASE_PARAMS},
        "decay_rate": 0.2,
        "form": "plain",
    }


def test_next_alpha_is_pure():
    controller = ExponentialDecayAlpha(decay_rate=0.1)
    before = dict(controller.state)
    assert controller.next_alpha(0.5, 0.0, 2, alpha0=0.8) == pytest.approx(0.8 * math.exp(-0.2))
    assert dict(controller.state) == before


@pytest.mark.parametrize(
    "n_envs, train_freq, epoch_length, n_steps, epochs",
    [
        (6, 1, 100, 1200, 12),  # rollouts of 6 steps end at 102, 204, 300, ...: epochs of 100 steps on average
        (1, 250, 100, 1000, 10),  # rollouts of 250 steps end 2 or 3 epochs each
        (6, 1, "episode", 2400, 12),  # Pendulum's episodes (200 steps) end in all six envs at once
    ],
)
def test_every_epoch_ends_once_with_rollouts_of_several_steps(n_envs, train_freq, epoch_length, n_steps, epochs):
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)
    model = DSAC("MlpPolicy", env, **dict(SMALL, learning_starts=0, train_freq=train_freq))
    controller = LinearDecayAlpha(gamma_decay=0.01, epoch_length=epoch_length, variance_source="reward", initial_alpha=0.5)
    model.learn(n_steps, callback=controller)
    assert model.num_timesteps == n_steps and controller.state["epoch"] == epochs
    assert model.ent_coef_value == pytest.approx(0.5 - 0.01 * epochs)


def test_epochs_without_a_signal_pass_instead_of_ending_together_later():
    # adjust_during_warmup with a rule that reads the critic's V: the warm-up epochs (20, ..., 100) have no
    # update to measure V on. They pass; the reference is the epoch ending at 120 and 140-200 adjust once each
    model = DSAC("MlpPolicy", "Pendulum-v1", **dict(SMALL, learning_starts=100))
    controller = ExponentialAdaptiveAlpha(beta=1.0, variance_source="return", window=100, epoch_length=20,
                                          initial_alpha=0.2, adjust_during_warmup=True)  # fmt: skip
    model.learn(200, callback=controller)
    assert controller.state["epoch"] == 4  # 9 before: the five held-back epochs ended at step 103, four at V = 1
    # V_0 is the mean predicted variance of the 19 updates before 120 (after steps 101-119)
    assert controller.state["reference"] == pytest.approx(np.mean(list(model.update_stats.return_variance)[:19]))


def test_the_reference_rollout_leaves_alpha_whatever_the_epochs_it_ends():
    from stable_baselines3.common.env_util import make_vec_env

    # Three envs whose episodes end together at 600 steps: three epochs in one rollout, the first of them the
    # relative scale's reference. V / V_0 = 1 there by construction, so none of them steps alpha
    model = DSAC("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=3, seed=0), **dict(SMALL, learning_starts=10))
    controller = ExponentialAdaptiveAlpha(beta=1.0, epoch_length="episode", initial_alpha=0.2)
    model.learn(603, callback=controller)
    assert controller.state["reference"] is not None and controller.state["epoch"] == 0
    assert model.ent_coef_value == pytest.approx(0.2)  # 0.074 before: two steps down at V = 1


def test_a_saved_state_that_measured_v_otherwise_starts_a_fresh_controller(tmp_path):
    model = DSAC("MlpPolicy", "Pendulum-v1", **SMALL)
    kwargs = dict(beta=0.5, epoch_length=50, window=50, initial_alpha=0.3)
    model.learn(300, callback=ExponentialAdaptiveAlpha(variance_source="reward", **kwargs))
    model.save(tmp_path / "model.zip")

    same = ExponentialAdaptiveAlpha(variance_source="reward", **kwargs)
    DSAC.load(tmp_path / "model.zip", env=model.get_env()).learn(50, callback=same, reset_num_timesteps=False)
    assert same.state["epoch"] == 5  # 4 epochs after the reference one, and one more
    loaded = DSAC.load(tmp_path / "model.zip", env=model.get_env())
    other = ExponentialAdaptiveAlpha(variance_source="critic_loss", **kwargs)
    with pytest.warns(UserWarning, match=r"saved with \{'variance_source': 'reward'\}.*starts afresh"):
        loaded.learn(50, callback=other, reset_num_timesteps=False)
    # The reward window and its reference are not the critic loss's: a new reference epoch, alpha from 0.3
    assert other.state["epoch"] == 0 and other.state["reference"] is not None
    assert loaded.ent_coef_value == pytest.approx(0.3)
    # Its window holds the critic losses of the updates since the resume, none of the reward window's values
    # (the last update's is read at the next rollout start)
    assert list(other.state["signal"]) == pytest.approx(list(loaded.update_stats.critic_loss)[-50:-1])


@pytest.mark.parametrize("algo", [SAC, TQC])
def test_a_controller_resumed_on_auto_ent_coef_takes_the_alpha_it_set_not_the_dual_steps(tmp_path, algo):
    """SAC / TQC's own dual step moves alpha in each train(); the controller sets it back before the next one."""

    class SaveAtRolloutStart(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if self.num_timesteps == 200:
                self.model.save(tmp_path / "model.zip")

    kwargs = dict(SMALL, policy_kwargs=dict(net_arch=[32, 32], **({"n_quantiles": 5} if algo is TQC else {})))
    model = algo("MlpPolicy", "Pendulum-v1", ent_coef="auto", **kwargs)
    controller = LinearDecayAlpha(gamma_decay=0.02, epoch_length=50, variance_source="reward", initial_alpha=0.2)
    model.learn(300, callback=CallbackList([controller, SaveAtRolloutStart()]))

    loaded = algo.load(tmp_path / "model.zip", env=model.get_env())
    saved = loaded.alpha_controller_state
    assert saved["alpha"] == pytest.approx(0.2 - 3 * 0.02)  # epochs at 100, 150, 200
    assert loaded.log_ent_coef.exp().item() != pytest.approx(saved["alpha"])  # the dual steps after the last one
    resumed = LinearDecayAlpha(gamma_decay=0.02, epoch_length=50, variance_source="reward", initial_alpha=0.2)
    resumed.init_callback(loaded)
    assert resumed.state["alpha"] == saved["alpha"] and resumed.state["epoch"] == 3
    assert loaded.log_ent_coef.exp().item() == pytest.approx(saved["alpha"])
