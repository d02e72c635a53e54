"""Benchmarks of hopper_mjx: each module measures one thing on the shared harness (`benchmarks.harness`).

    physics         the physics backends against MuJoCo's own C batch stepping, per lane count
    solver          MJX's solver settings: speed against contact quality
    env             the env step against bare physics
    train           the training iteration against collection alone and against C batch stepping
    substep         where one mujoco-c physics substep goes: MuJoCo's step, the host copies, the rest
    scaling         lanes on one CPU device against two
    peers           our DDPG against Brax's SAC and PPO on the same env, lanes and budget
    time_to_target  training seconds to a policy that balances, ours against Brax's PPO and SAC
    evaluation      eval.py on the results table's columns (none, baseline, the committed policies)
    render          the tables of README.md and docs/ from benchmarks/results/*.json

`python -m benchmarks --full` runs them all, then renders the tables.
"""
