"""Parameter-conditioned value functions and the safety filter built on them."""
