"""Training an SB3 tuner on ``SurfTrack-v0``: algorithms, hyperparameters and the model
(:mod:`.sb3_factory`), the envs (:mod:`.sb3_envs`), callbacks (:mod:`.callbacks`), run folders and
``--resume`` (:mod:`.checkpoints`), the request and its plan (:mod:`.plan`), one run
(:mod:`.run`), fine-tuning to one part (:mod:`.finetune`), Optuna (:mod:`.hpo`), and a trained
model as a tuner of the evaluation (:mod:`.sb3_tuner`).
"""
