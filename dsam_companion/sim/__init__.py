"""Experiments in simulation: in-process closed-loop runner, metrics, plots, the dsam-sim CLI."""
