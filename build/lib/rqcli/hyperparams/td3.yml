# TD3 priors (rl_zoo3). A TD3 prior needs --prior-std to customize (it is deterministic).
default:
  n_timesteps: 1.0e5
  policy: MlpPolicy
  noise_type: normal
  noise_std: 0.1
mountaincar:
  n_timesteps: 3.0e5
  policy: MlpPolicy
  noise_type: ornstein-uhlenbeck
  noise_std: 0.5
hopper: &mujoco
  n_timesteps: 1.0e6
  policy: MlpPolicy
  learning_starts: 10000
  noise_type: normal
  noise_std: 0.1
ant: *mujoco
humanoid: *mujoco
