"""Stable-Baselines3 agents trained and run under the safety filter."""
