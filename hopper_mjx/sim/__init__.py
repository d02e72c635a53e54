"""The simulation layer: the robot (MJCF -> MuJoCo and MJX models, ids), the batched physics step on MJX or
MuJoCo's C engine, and the signals the controllers and the policy read."""
