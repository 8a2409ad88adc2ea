# DSAC hyperparameters for rl-zoo3 (`python -m rl_zoo3.train --algo dsac --env <id>`).
#
# MuJoCo tasks without a paper result run the DSAC-T baseline with the DSAC defaults (the DSAC-T
# reference's July-2025 critic loss, SB3 SAC's update schedule: lr 3e-4, policy_delay 1) on SAC's
# 2 x 256 ReLU networks and the 1e4-step warm-up of rl-zoo3's SAC and TQC presets. Humanoid and
# Swimmer carry the paper's Table 2 set (5 x 256 GELU, buffer 5e5, batch 256, gamma 0.99, policy
# delay 2, tau 0.001, reward scale 0.2, clip bound 10, 6 actor envs, the paper's critic loss) with
# the variant the paper reports best, the
# exponential variance-adaptive controller, as a YAML callback (measured here: see Humanoid-v4).
# The other four variants of the paper are `-params` overrides (docs: guide/rl_zoo.md), for
# example the DSAC-T baseline:
#   python -m rl_zoo3.train --algo dsac --env Swimmer-v4 -params callback:None

# With the nets it was measured with, DSAC-T's (the class default then): 10 seeds at 10 000 steps, next to SAC
# and TQC (benchmarks/learning.py, protocol pendulum)
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=[256, 256, 256], activation_fn=nn.GELU)"

# As rl-zoo3's SAC and TQC "mujoco-defaults", with their networks: on Hopper-v4 (5 seeds) DSAC-T's
# 3 x 256 GELU learned less at 100k steps (benchmarks/learning.py, protocols ablation-hopper and
# hopper); measured on Hopper and InvertedDoublePendulum only, with the paper's critic loss (the
# default then; the July-2025 loss was measured on Hopper-v4 with DSAC-T's nets: ablation-hopper)
mujoco-defaults: &mujoco-defaults
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

# The paper's Table 2, with the DSAC-T reference's learning rates (Table 2 gives none) and its
# tau_b = tau (the DSAC default tau_b=None)
paper-table-2: &paper-table-2
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  n_envs: 6
  buffer_size: 500000
  batch_size: 256
  gamma: 0.99
  learning_rate: !!float 1e-4
  # The dual alpha update's (and Humanoid's target_entropy below): they act under -params callback:None,
  # the DSAC-T baseline; while the controller drives alpha the dual update is off
  ent_coef_learning_rate: !!float 3e-4
  policy_delay: 2
  tau: 0.001
  reward_scale: 0.2
  clip_bound: 10.0
  critic_loss: dsac-t
  learning_starts: 10000
  policy_kwargs: "dict(net_arch=[256, 256, 256, 256, 256], activation_fn=nn.GELU)"
  callback:
    - sb3_dsac.callbacks.ExponentialAdaptiveAlpha:
        beta: 1.0
        # The critic loss, relative to its first epoch after learning starts (docs: guide/controllers.md, "The scale of V")
        variance_source: critic_loss
        variance_scale: relative
        window: 1000
        epoch_length: 1000
        initial_alpha: 0.2
        v_low: 0.05
        v_high: 0.5

# Humanoid's actions are bounded by +-0.4: the reference's target entropy -dim(A) is in those units.
# Measured on Humanoid-v4 (benchmarks/learning.py protocol paper-humanoid, 500 000 steps, seeds 0-3;
# docs/results/paper.md): this entry as shipped is the exp-adaptive row, and it did not beat the
# DSAC-T baseline (`-params callback:None`, the dsac-t row): final-window IQM 324 [292, 392] against
# 430 [361, 563], inconclusive (intervals overlap), P(a seed beats a baseline seed) 0.06. Its
# controller held alpha at alpha_min from about 70 000 steps on. The paper's linear variance-adaptive rule on
# this entry (protocol paper-humanoid-linear, seeds 0-3) scored 280 [258, 298]: every seed below every
# baseline seed, not reproduced at this budget. The entry stays the paper's.
Humanoid-v4:
  <<: *paper-table-2
  target_entropy: reference
Humanoid-v5:
  <<: *paper-table-2
  target_entropy: reference
# Measured on Swimmer-v4 (benchmarks/learning.py protocol paper-swimmer, 1 000 000 steps, seeds 0-3;
# docs/results/paper.md): this entry as shipped is the exp-adaptive row, and it did not beat the
# DSAC-T baseline (`-params callback:None`, the dsac-t row): final-window IQM 33 [27, 47] against
# 45 [39, 47], inconclusive (intervals overlap), P(a seed beats a baseline seed) 0.25. Its controller
# held alpha at alpha_min from about 30 000 steps on, until V fell below the band late in two seeds
# (626 000 and 921 000 steps). Neither row is near the paper's Figure 3 (about 150 and 75 at 1.5e6
# steps); the Table 2 gamma is 0.99, where rl-zoo3's SAC and TQC Swimmer presets take 0.999. The paper's
# linear variance-adaptive rule on this entry (protocol paper-swimmer-linear, seeds 0-3) scored 36 [10, 40],
# inconclusive against the baseline (P 0.06), alpha at alpha_min from about 17 000 steps. The entry stays
# the paper's.
Swimmer-v4: *paper-table-2
Swimmer-v5: *paper-table-2

HalfCheetah-v4: *mujoco-defaults
HalfCheetah-v5: *mujoco-defaults
Ant-v4: *mujoco-defaults
Ant-v5: *mujoco-defaults
Hopper-v4: *mujoco-defaults
Hopper-v5: *mujoco-defaults
Walker2d-v4: *mujoco-defaults
Walker2d-v5: *mujoco-defaults
InvertedDoublePendulum-v4: *mujoco-defaults
InvertedDoublePendulum-v5: *mujoco-defaults
