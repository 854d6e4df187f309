# SAC tuner for SurfTrack-v0 — rl-baselines3-zoo format (see ppo.yml).
SurfTrack-v0:
  n_timesteps: 100000
  policy: MlpPolicy
  n_envs: 2
  # Off-policy: SB3 stores raw obs/rewards in the replay buffer and normalises them when sampling
  # with the current statistics, so VecNormalize is safe here; reward normalisation (and its
  # ±10 clip) keeps the critic's targets bounded despite rare 1e4-sized force-spike rewards.
  normalize: true
  env_kwargs:
    profile: generator
    randomize: true
    randomization: plausible
    action_mode: eps_gains
    plant: servo           # the servo plant (docs/physics.md, "The servo plant"), evaluations report on pybullet
  learning_rate: 0.0003
  buffer_size: 100000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.98
  tau: 0.02
  train_freq: 1
  gradient_steps: -1       # one gradient step per env step collected (n_envs per vec step)
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[64, 64])"

# The model selection of train/train.py, beside the env's block: rl-zoo reads only that block
# (and would pass an unknown key of it to the algorithm). eval_cells: cells drawn from the
# plausible set (a fixed seed, surftrack_env/cells.py) that each validation profile also runs on,
# besides the nominal cell; 0 chooses on the nominal cell alone, as before.
selection:
  eval_cells: 2
