# rl-zoo3 2.9.2 has no tqc entry for InvertedDoublePendulum-v4; benchmarks/learning.py uses this one,
# rl-zoo3's own "mujoco-defaults" of hyperparams/tqc.yml (HalfCheetah-v4, Hopper-v4, ...). Every other env
# of the benchmark reads rl-zoo3's own tqc.yml.
InvertedDoublePendulum-v4:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
