# SAC priors, keyed by task. MountainCar: rl_zoo3's MountainCarContinuous-v0 entry with the
# paper's 1e5 steps (Table 2); parking: Table 2 / docs/tasks.md ("Parking"); MuJoCo: rl_zoo3 defaults.
default:
  n_timesteps: 1.0e5
  policy: MlpPolicy
mountaincar:
  n_timesteps: 1.0e5        # Table 2
  policy: MlpPolicy
  learning_rate: 3.0e-4
  buffer_size: 50000
  batch_size: 512
  ent_coef: 0.1
  train_freq: 32
  gradient_steps: 32
  gamma: 0.9999
  tau: 0.01
  learning_starts: 0
  use_sde: true
  policy_kwargs: "dict(log_std_init=-3.67, net_arch=[64, 64])"
parking:
  n_timesteps: 8.0e5        # Table 2
  policy: MlpPolicy
  n_envs: 4
  learning_rate: 1.0e-3
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.95
  ent_coef: 0.0097          # Table 4 (alpha of the RL prior)
  policy_kwargs: "dict(net_arch=[256, 256, 256])"
hopper:
  n_timesteps: 1.0e6
  policy: MlpPolicy
  learning_starts: 10000
ant:
  n_timesteps: 1.0e6
  policy: MlpPolicy
  learning_starts: 10000
humanoid:
  n_timesteps: 2.0e6
  policy: MlpPolicy
  learning_starts: 10000
