"""Evaluation: Table I, plots, real-data replays."""
