"""beadpress: periodic crystals of frictionless Hertzian beads under triaxial compression.

Quick use::

    import beadpress
    res = beadpress.run(beadpress.Config())      # BCC 4x4x4, hydrostatic 1e-3 Y, writes runs/...
    res.summary["phi"]
"""

__version__ = "0.1.0"

_LAZY = {"Config": "beadpress.engine.config", "ConfigError": "beadpress.errors",
         "Packing": "beadpress.engine.config", "Material": "beadpress.engine.config",
         "Loading": "beadpress.engine.config", "Output": "beadpress.engine.config", "Engine": "beadpress.engine.config",
         "Result": "beadpress.engine.simulate", "Simulation": "beadpress.engine.simulate",
         "SimulationError": "beadpress.engine.simulate", "run": "beadpress.engine.simulate",
         "resume": "beadpress.engine.simulate", "load": "beadpress.engine.simulate",
         "BeadpressError": "beadpress.errors"}


def __getattr__(name):
    # lazy: `import beadpress.structure` must not load (and compile) the engine
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'beadpress' has no attribute {name!r}")


def __dir__():
    # the lazy names are part of the API: dir(), tab completion and help() list them
    return sorted(set(globals()) | set(_LAZY))

__all__ = ["BeadpressError", "Config", "ConfigError", "Engine", "Loading", "Material", "Output", "Packing", "Result",
           "Simulation", "SimulationError", "__version__", "load", "resume", "run"]
