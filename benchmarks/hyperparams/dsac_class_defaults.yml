# DSAC("MlpPolicy", env) with the class defaults, and rl-zoo3's 1e4-step warm-up of its SAC and TQC
# MuJoCo presets: the `humanoid` protocol's dsac row of benchmarks/learning.py (the used-by line).
Humanoid-v4:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000
