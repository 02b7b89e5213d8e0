"""Companion runtime: the flight loop, state machine, failsafes, systemd service, CLI."""
