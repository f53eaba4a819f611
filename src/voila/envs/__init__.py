"""Simulators: each gives a true WorldModel, a Task and a Gymnasium environment."""
