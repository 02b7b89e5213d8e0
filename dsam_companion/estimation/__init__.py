"""State estimation: EKF, low-pass filters, external-wrench estimate."""
