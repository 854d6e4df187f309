# RecurrentPPO (sb3-contrib) tuner for SurfTrack-v0 — rl-baselines3-zoo format (see ppo.yml; the
# zoo names the algorithm ppo_lstm: `python -m rl_zoo3.train --algo ppo_lstm --env SurfTrack-v0
# -conf train/hyperparams/recurrentppo.yml`). An LSTM carries what the policy has seen of the
# pass, so the cell is inferred in its state rather than from a window of past decisions.
# The env settings are ppo.yml's (domain randomisation, servo plant, observation version 3).
SurfTrack-v0:
  n_timesteps: 100000
  policy: MlpLstmPolicy
  n_envs: 2
  normalize: true
  env_kwargs:
    profile: generator     # a new training profile per episode, never held-out/validation
    randomize: true        # a new cell and set-point per episode: F_d, feed and
    randomization: plausible # every unknown of the plausible set (surftrack_env/cells.py)
    action_mode: eps_gains
    plant: servo           # the servo plant (docs/physics.md, "The servo plant"), evaluations report on pybullet
    observation_version: 3 # as ppo.yml, so the two are compared on one observation
  n_steps: 512             # per env: 1024 decisions per update ≈ 2 episodes per env
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  # a small LSTM (32 units, one layer): the deployed policy runs once per decision inside a 10 ms
  # cycle on the cell PC; the actor's MLP after it is ppo.yml's 64 x 64. The critic has its own
  # LSTM (sb3-contrib's default), so the actor's state is the only state the deployed graph keeps.
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-0.5, lstm_hidden_size=32, n_lstm_layers=1, enable_critic_lstm=True)"

# The model selection of train/train.py (see ppo.yml).
selection:
  eval_cells: 2
