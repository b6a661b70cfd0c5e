"""The robot's side of dqnbot: the wire protocol, kinematics, safety and hardware drivers.

This package is the base layer: it imports neither torch nor pymunk, so a Raspberry Pi
installs it alone (``pip install dqnbot[pi]``).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dqnbot")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
