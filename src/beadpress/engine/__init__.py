"""The simulation engine: one module per physical concept.

``lattice`` (starting crystals), ``contact`` (the pair law), ``cell`` (the periodic box), ``state`` (what
a step changes), ``neighbours`` (the Verlet list), ``integrator`` (time step, damped leapfrog),
``controller`` (PeriTriax stress control), ``observables`` (force pass, stress, energy), ``simulate``
(the run loop), ``writers`` (outputs applied by the loop on triggers), ``checkpoint`` (exact resume),
``config`` (validated run configuration), ``rundir`` (the run directory's files and the schema of its
summary), ``io`` (writing frames and the time series; frames are read by :mod:`beadpress.frames`).  The
compiled kernels are private (``_kernels``).  The engine never imports ``beadpress.study``, and
``beadpress.structure`` only inside the functions that use it (the crystal geometry of ``lattice``, reading
start structures, identifying the final structure when asked: ``output.identify``), so loading the engine
does not load it.
"""
