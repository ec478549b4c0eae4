"""Evaluation: `metrics` (FGD, Var, MaxV, beat alignment, realism statistics, speech-motion
correlation), `autoencoder` (the motion autoencoder FGD uses), `run` (the `evaluate` command:
tables and plots)."""
