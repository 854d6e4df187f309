"""Helpers shared by the training and fine-tuning tests."""

from __future__ import annotations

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
