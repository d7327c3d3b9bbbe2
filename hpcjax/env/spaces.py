"""The environment's shapes and action bounds: what a learner is written against.

Per learning step the environment hands over, for the four gait phases (STF, STE, SWF, SWE),
the robot state x (N_PHASES, N_X) = [stance symmetry, step symmetry, dP, dD] and the human
state z (N_Z,) = [stance symmetry, step symmetry], and takes the robot's actions u
(N_PHASES, N_U) = [dK, dB, dtheta_e] and the human's v (N_PHASES,), all in network units
[-1, 1]. Plain Python and NumPy only (a module-level jnp constant in a module first imported
inside a trace would be a leaked tracer).
"""
from __future__ import annotations

N_PHASES = 4
N_X = 4  # robot state per phase: [dtau, dlam, dP, dD]
N_Z = 2  # human state: [dtau, dlam]
N_U = 3  # robot action per phase: [dK, dB, dtheta_e]
N_V = 1  # human action per phase: step-length offset

# (K, B, theta_e) bounds per phase (STF, STE, SWF, SWE), from the authors' scripts: one unit of
# robot action is this much impedance (the default of learn.action_bounds)
ACTION_BOUNDS = ((0.1, 0.01, 0.02), (0.01, 0.01, 0.02), (0.005, 0.001, 0.02), (0.005, 0.001, 0.02))
