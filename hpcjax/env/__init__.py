"""The environment the learners act on: the walker with its prosthesis, seen one gait cycle at a
time, as pure, jittable, vmappable functions with the parameters (a `TrialConfig`'s fields,
hpcjax.train.trial) kept apart from the state (gymnax's EnvParams / step_env style).

One learning step's trip through it, top to bottom:
  rollout  evaluate the walker at impedance I (12,) with the human offset: 2.2 s of walking
           (the physics of hpcjax.sim, the FS-IC of hpcjax.control, sensor noise) -> `Gait`
           (features, status and the authors' per-phase cost of hpcjax.gait)
  observe  the gait -> normalised features f (4, 4) (what the cost reads), the robot state
           x (4, 4) and the human state z (2,) the networks read; the human offset from v
  cost     the stage cost U of paper eq. 7 and its split into a robot's and a human's part
           (the learner only consumes it: hpcjax.learn.registry binds each algorithm's)
  action   the action bounds, network units -> impedance increments, exploration noise,
           clipping, and the next impedance (reset phases back to the initial one)
  resets   the safety rules: per-phase reset, reset-all, network re-initialisation
  spaces   the shapes: x (4, 4), z (2,), u (4, 3), v (4,), and the action bounds

This package imports nothing at load time: the learners read `spaces` and `cost` without
pulling in the simulator.
"""
