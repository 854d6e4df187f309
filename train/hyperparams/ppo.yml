# PPO tuner for SurfTrack-v0 — rl-baselines3-zoo format (the env id is the top-level key), read by
# train/train.py and by `python -m rl_zoo3.train --algo ppo --env SurfTrack-v0 -conf <this file>`.
# Numbers in exponent notation need a dot or !!float for plain PyYAML (zoo): 0.0003, not 3e-4.
SurfTrack-v0:
  # wall time: docs/results.md ("Speed and times") has the main job's measured figure.
  n_timesteps: 100000
  policy: MlpPolicy
  n_envs: 2
  # Observations mix N, mm and curvature·radius scales; per-decision rewards span 0.1 to 1e4
  # (a 2 % force error costs 1, a touchdown spike thousands), so obs AND reward are normalised
  # (reward clipped at ±10 std of the discounted return; gamma follows the algorithm's).
  normalize: true
  env_kwargs:
    profile: generator     # a new training profile per episode, never held-out/validation
    randomize: true        # a new cell and set-point per episode: F_d, feed and
    randomization: plausible # every unknown of the plausible set (surftrack_env/cells.py)
    action_mode: eps_gains
    plant: servo           # the servo plant (docs/physics.md, "The servo plant"), evaluations report on pybullet
    observation_version: 3 # the force ripple and three decisions of history: the cell inferred in context
  n_steps: 512             # per env: 1024 decisions per update ≈ 2 episodes per env
  batch_size: 128
  n_epochs: 10
  gamma: 0.98              # horizon ≈ 50 decisions = 12 s ≈ 15 mm of travel (> the 10 mm preview)
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-0.5)"

# The model selection of train/train.py, beside the env's block: rl-zoo reads only that block
# (and would pass an unknown key of it to the algorithm). eval_cells: cells drawn from the
# plausible set (a fixed seed, surftrack_env/cells.py) that each validation profile also runs on,
# besides the nominal cell; 0 chooses on the nominal cell alone, as before.
selection:
  eval_cells: 2
