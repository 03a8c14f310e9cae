# A2C priors (rl_zoo3 values).
default:
  n_timesteps: 1.0e5
  policy: MlpPolicy
cartpole:
  n_envs: 8
  n_timesteps: 5.0e5
  policy: MlpPolicy
  ent_coef: 0.0
