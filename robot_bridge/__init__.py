"""The robot's side of dqnbot: the wire protocol, kinematics, safety and hardware drivers.

This package is the base layer: it imports neither torch nor pymunk, so a Raspberry Pi
installs it alone (``pip install dqnbot[pi]``).
"""
