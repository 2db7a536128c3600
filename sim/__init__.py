"""Simulators: the paper's plant and scenarios, a longitudinal vehicle, attackers, baselines."""
