"""Stability verification of the flight controller with Drake (issue 3): linearisation, eigenvalues, margins,
LQR comparison, Lyapunov function, region of attraction and the report (``swarm verify``)."""
