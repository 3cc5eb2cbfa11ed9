"""What is known of a model and its filter: closed-loop rollouts and their statistics, the
falsifier, certificates, agreement with a grid solver, and the evaluation tables."""
