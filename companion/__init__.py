"""Onboard companion computer: monocular tracker, scale EKF, vision position and setpoints."""
