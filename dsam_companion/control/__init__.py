"""Controllers: NMPC-FF, INDI, tilt-prioritised attitude, allocation, schemes."""
