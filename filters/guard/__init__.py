"""The safety filter: which action an env receives, decided from the value function alone.
It imports nothing of ``filters`` but the model."""
