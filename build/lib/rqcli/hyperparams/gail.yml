# GAIL priors (appendix Table 3). The generator algorithm is the expert's family, with that
# family's hyperparameters for the task; these are GAIL's own settings.
default:
  demo_episodes: 100
  n_timesteps: 1.0e5
  demo_batch_size: 1024
  gen_replay_buffer_capacity: 2048
  n_disc_updates_per_round: 4
cartpole:
  demo_episodes: 1000       # Table 3 expert_min_episodes
  n_timesteps: 1.0e5
  demo_batch_size: 1024
  gen_replay_buffer_capacity: 2048
  n_disc_updates_per_round: 4
mountaincar:
  demo_episodes: 10000      # Table 3
  n_timesteps: 1.0e5
  demo_batch_size: 1024
  gen_replay_buffer_capacity: 2048
  n_disc_updates_per_round: 4
highway: &highway
  demo_episodes: 1000
  n_timesteps: 5.0e5
  demo_batch_size: 1024
  gen_replay_buffer_capacity: 2048
  n_disc_updates_per_round: 4
highway-fast: *highway
parking:
  demo_episodes: 10000
  n_timesteps: 8.0e5
  demo_batch_size: 1024
  gen_replay_buffer_capacity: 2048
  n_disc_updates_per_round: 4
