algo: ppo
env_id: SurfTrack-v0
hyperparams:
  n_timesteps: 300000
  policy: MlpPolicy
  n_envs: 2
  normalize: true
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 0.0003
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: dict(net_arch=[64, 64], log_std_init=-0.5)
env_kwargs:
  profile: generator
  randomize: true
  randomization: plausible
  action_mode: eps_gains
  plant: servo
  observation_version: 3
  decision_interval: 25
  initial_eps: 0.0
  tuning_limits:
    eps: [0.0, 0.6]
    kp_scale: [0.4, 1.2]
    ki_scale: [0.0, 2.0]
    kd_scale: [0.0, 2.0]
seed: 0
n_timesteps: 300000
n_envs: 2
vec_env: subproc
device: cpu
observation_space:
  shape: [38]
  dtype: float32
action_space:
  shape: [4]
  dtype: float32
  low: [-1.0, -1.0, -1.0, -1.0]
  high: [1.0, 1.0, 1.0, 1.0]
normalize:
  enabled: true
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  clip_reward: 10.0
  gamma: 0.98
eval:
  profiles: ['validation:0', 'validation:2', 'validation:8', 'validation:11']
  freq: 20000
  n_episodes: 12
  deterministic: true
  n_cells: 2
  cell_seed: 20261224
  cells:
  - index: -1
    stiffness_scale: 1.0
    damping_n_s_mm: null
    friction: null
    cmd_latency_cycles: null
    sensor_noise_scale: null
    cmd_interpolation: null
    noise_at_output: null
    roughness_scale: null
    tag: ''
  - index: 0
    stiffness_scale: 1.5542475615257967
    damping_n_s_mm: 0.06937627181430038
    friction: 0.5018127321777583
    cmd_latency_cycles: 2
    sensor_noise_scale: 1.012773318302222
    cmd_interpolation: hold
    noise_at_output: false
    roughness_scale: 1.0527536018559212
    tag: ''
  - index: 1
    stiffness_scale: 1.229966736368615
    damping_n_s_mm: 0.06821757862483066
    friction: 0.7415532502313291
    cmd_latency_cycles: 3
    sensor_noise_scale: 1.2321500907983012
    cmd_interpolation: hold
    noise_at_output: true
    roughness_scale: 1.4294564402110876
    tag: ''
checkpoints:
  freq: 20000
versions:
  surftrack: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
  python: 3.11.7
  pybullet: 3.2.7
git:
  commit: 076eb73c6c547878dd0321296dba1abdbd0c4e20
  dirty: false
created: '2026-12-24T04:07:54+00:00'
resumed_from: null
training:
  status: finished
  num_timesteps: 300032
  wall_s: 354.1
  eval_wall_s: 36.7
  env_steps_per_s: 847.2
