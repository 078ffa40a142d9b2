"""The learned models and their baselines."""
