"""beadpress: periodic crystals of frictionless Hertzian beads under triaxial compression.

Quick use::

    import beadpress
    res = beadpress.run(beadpress.Config())      # BCC 4x4x4, hydrostatic 1e-3 Y, writes runs/...
    res.summary["phi"]
"""

__version__ = "0.1.0"

from beadpress.config import Config, ConfigError  # noqa: E402
from beadpress.simulate import Result, Simulation, SimulationError, run  # noqa: E402

__all__ = ["Config", "ConfigError", "Result", "Simulation", "SimulationError", "run", "__version__"]
