"""paddypilot: steer a boat along rice-paddy crop rows with a MAVLink companion computer.

Subpackages (each a top-level folder of the repository, mapped here by pyproject.toml):

``paddypilot.vision``
    pure image -> rows (the detector of Yu et al., Remote Sens. 2021, 13, 901);
``paddypilot.guidance``
    pure geometry and control: rows -> errors -> commands;
``paddypilot.companion``
    the process: frame sources, the MAVLink link, the loop, the log, the CLI;
``paddypilot.sim``
    synthetic paddy imagery with ground truth, the simulated autopilot, ArduPilot SITL.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("paddypilot")
except PackageNotFoundError:  # run from a source tree that is not installed
    __version__ = "0+unknown"
