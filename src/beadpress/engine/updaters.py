"""What acts on a run between its chunks of steps, besides the integrator (HOOMD-blue's updaters and computes).

The run loop (:func:`beadpress.engine.simulate._drive`) advances, samples and fires the writers; everything
else it asks of the objects here:

* :class:`Stability` -- the *updater* at the controller's stop: records the as-stopped state the first time the
  test passes, certifies the state (:meth:`Simulation.certify`, the lowest eigenvalues of the enthalpy
  Hessian of a copy relaxed at fixed cell), and kicks a saddle down along a seeded random direction of its
  unstable subspace (``loading.on_unstable = "kick"``), holding the convergence test off for
  ``loading.kick_steps`` steps or until the kicked mode has raised the unbalanced force; it owns the end
  state's certificate;
* :func:`identify` -- the *compute* of the structure verdict (:func:`beadpress.structure.phase_summary`),
  timed into ``sim.timers["identify"]``.
"""

from __future__ import annotations

import time

from beadpress.engine._kernels import engine as _k


def identify(sim) -> tuple:
    """(verdict, fractions) of the present packing of ``sim`` (:func:`beadpress.structure.phase_summary`)."""
    from beadpress.structure import phase_summary

    t0 = time.perf_counter()
    out = phase_summary(sim.state.lengths, sim.state.positions)
    sim.timers["identify"] = sim.timers.get("identify", 0.0) + time.perf_counter() - t0
    return out


class Stability:
    """The controller's stop, followed (an updater with its own trigger: the end of a kick's hold).

    ``run`` is the loop's :class:`beadpress.engine.writers.Run` (its ``phase`` hook and ``writers``);
    ``armed`` the loop's list that, while non-empty, makes a signal interrupt at once (the certificate works on
    a copy, so the state is untouched and the checkpoint then written says the certificate is pending)."""

    def __init__(self, sim, run, armed: list):
        self.sim, self.run, self.armed = sim, run, armed
        self.certificate = None  # the end state's certificate, once accepted

    def next_after(self, step: int) -> int | None:
        """The end of a kick's hold (the loop stops there: the test counts again), or None."""
        return self.sim.hold_until if self.sim.hold_until > step else None

    def after_chunk(self) -> None:
        """A kicked mode that has raised the unbalanced force above the tolerance ends the hold: a convergence
        from now on is a new stop."""
        sim = self.sim
        if sim.hold_until > sim.state.step and sim.state.memory.unbalanced[0] > sim.config.loading.max_unbalanced:
            sim.hold_until = sim.state.step

    def at_stop(self, status: int) -> int:
        """``status`` of a chunk; when the controller's test has passed (CONVERGED): record the as-stopped state
        the first time, then certify and accept (CONVERGED), or kick and go on (CHUNK_DONE)."""
        if status != _k.CONVERGED:
            return status
        sim, run = self.sim, self.run
        ld, o = sim.config.loading, sim.config.output
        first = sim.as_stopped is None
        if first:
            sim.as_stopped = sim.stopped_record()  # what YADE's controller would report (as_stopped)
        if sim.state.step < sim.hold_until:
            return _k.CHUNK_DONE  # a kicked mode is still being given time to grow
        if not o.stability:
            return status
        sim.pending_certificate = True
        if first:  # nothing seeded has acted yet (if the protocol draws nothing before a kick): a branch point
            for w in run.writers:
                w.branch_point(run)
        self.armed.append(True)
        run.phase("certifying stability")
        at_branch_point = sim.kicks == 0 and sim.as_stopped["step"] == sim.state.step  # nothing seeded acted yet
        key = sim.state_key() if at_branch_point else None
        cert = sim.certify()
        if at_branch_point:
            for w in run.writers:
                w.branch_certified(run, cert, key)
        kick = not cert.stable and ld.on_unstable == "kick" and sim.kicks < ld.max_kicks
        if kick and o.identify and sim.as_stopped["phase"] is None:
            sim.as_stopped["phase"] = identify(sim)[0]  # the as-stopped state is about to change
        self.armed.clear()
        sim.pending_certificate = False
        if not kick:
            self.certificate = cert
            return status
        # an instability in progress: push the packing down from the saddle and keep running
        run.phase(f"unstable ({cert.negative_modes} negative modes): kick {sim.kicks + 1}/{ld.max_kicks}")
        sim.kick(cert, ld.kick_size(sim.config.packing.perturbation))
        sim.hold_until = sim.state.step + ld.kick_steps
        return _k.CHUNK_DONE

    def final(self):
        """The end state's certificate (taken now if no stop accepted one: ``output.stability``), or None."""
        if self.sim.config.output.stability and self.certificate is None:
            self.run.phase("certifying stability")
            self.certificate = self.sim.certify()
        return self.certificate
