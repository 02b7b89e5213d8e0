"""SITL: independent numpy physics of the DSAM (plant, rotors, servos, world, sensors)."""
