"""jaxves: differentiable electrohydrodynamics of deflated vesicles in pulsed DC fields."""
from .config import Numerics, Physics
from .geometry import Shape, sphere, spheroid

__version__ = "0.1.0"
from . import pulses
from .diagnostics import Result
from .integrate import SimulationError, simulate
from .shapes import stress_free_shape
