"""Stable-Baselines3 agents trained and run under the safety filter, on N single envs or one native vector env."""
