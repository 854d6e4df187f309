"""Helpers shared by the training, fine-tuning and recurrent-policy tests."""

from __future__ import annotations

from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback


class InterruptAt(BaseCallback):
    """Raise KeyboardInterrupt (as Ctrl-C would) once ``n`` steps are done."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.n:
            raise KeyboardInterrupt
        return True


def finish_run_folder(folder: Path, env, algo: str, kw: dict, normalize: bool, n_act: int) -> Path:
    """The rest of a made-up run folder beside its ``model.zip``: with ``normalize`` a
    VecNormalize of made-up statistics (seeded), and the ``config.yml`` a model is loaded with
    (its algorithm, env kwargs and spaces); the env is closed."""
    import numpy as np
    import yaml
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    n_obs = env.observation_space.shape[0]
    if normalize:
        vn = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=True, norm_reward=False)
        rng = np.random.default_rng(2)
        vn.obs_rms.mean = rng.normal(0.0, 0.5, n_obs)
        vn.obs_rms.var = rng.uniform(0.05, 3.0, n_obs)
        vn.save(str(folder / "vecnormalize.pkl"))
    cfg = {
        "algo": algo,
        "env_kwargs": kw,
        "normalize": normalize,
        "observation_space": {"shape": [n_obs], "dtype": "float32"},
        "action_space": {"shape": [n_act], "low": -1.0, "high": 1.0},
    }
    (folder / "config.yml").write_text(yaml.safe_dump(cfg))
    env.close()
    return folder


def make_recurrent_run(
    folder: Path,
    *,
    profile: str = "exp1",
    dx_mm: float = 0.05,
    hidden: int = 8,
    n_layers: int = 1,
    normalize: bool = True,
    perturb: float = 0.3,
) -> Path:
    """A run folder (docs/interfaces.md) with an untrained sb3-contrib ``RecurrentPPO``
    (``MlpLstmPolicy``, an LSTM of ``hidden`` units) on the env's spaces, observation version
    :data:`~surftrack_env.observation.OBS_VERSION`, mode ``eps_gains``: its action head is biased
    to the paper's exp1 gains with ε = 0.12 (a stable loop on the nominal cell), its weights
    scaled to a gain of ≈ 0.1 and the LSTM's perturbed by ``perturb``, so the action depends on
    the observations and the state. With
    ``normalize`` a VecNormalize of made-up statistics sits beside it."""
    import gymnasium as gym
    import torch
    from sb3_contrib import RecurrentPPO

    import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
    from surftrack_env.controller import ControllerGains
    from surftrack_env.observation import OBS_VERSION

    folder.mkdir(parents=True, exist_ok=True)
    kw = {
        "profile": profile,
        "action_mode": "eps_gains",
        "dx_mm": dx_mm,
        "decision_interval": 25,
        "observation_version": OBS_VERSION,
    }
    env = gym.make("SurfTrack-v0", **kw)
    env.reset(seed=0)
    target = env.unwrapped.tuning.action_for(ControllerGains.paper_exp1(eps=0.12))
    model = RecurrentPPO(
        "MlpLstmPolicy",
        env,
        n_steps=16,
        batch_size=16,
        policy_kwargs={"net_arch": [16], "lstm_hidden_size": hidden, "n_lstm_layers": n_layers},
        seed=0,
    )
    with torch.no_grad():
        gen = torch.Generator().manual_seed(1)
        for prm in model.policy.lstm_actor.parameters():
            prm.add_(torch.randn(prm.shape, generator=gen) * perturb)
        model.policy.action_net.weight.mul_(10.0)  # SB3's 0.01-gain head → ≈ 0.1: state matters
        model.policy.action_net.bias.copy_(torch.as_tensor(target, dtype=torch.float32))
    model.save(folder / "model.zip")
    return finish_run_folder(folder, env, "recurrentppo", kw, normalize, 4)
