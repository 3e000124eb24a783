"""Error flags set inside ``jit`` and raised by the host-side runner.

A step never raises: it ORs bits into ``SimState.error`` and remembers the
first step at which a bit was set (``SimState.error_step``) and a particle
that set it (``SimState.error_particle``). The runner checks
the flags after every chunk; overflow is recovered from (reallocate, re-run
the chunk), the others stop the run with :class:`SimulationError`.
"""

from __future__ import annotations

NEIGHBOUR_OVERFLOW = 1 << 0  # a neighbour-list row or cell overflowed its capacity
NON_FINITE = 1 << 1  # NaN or inf in positions or velocities
EXCESSIVE_OVERLAP = 1 << 2  # an overlap exceeded MAX_OVERLAP_RATIO of the smaller radius
UNSTABLE_STEP = 1 << 3  # dt exceeded the critical step of a contact's normal or sticking tangential spring, as it is now
RUNAWAY_SPIN = 1 << 4  # a particle turned more than MAX_ROTATION_PER_STEP radians in one step

_MESSAGES = {
    NEIGHBOUR_OVERFLOW: "neighbour list overflowed its capacity",
    NON_FINITE: "NaN or inf appeared in positions or velocities (unstable: reduce dt, see jaxdem.recommended_step)",
    EXCESSIVE_OVERLAP: "an overlap exceeded half the smaller radius (dt too large for the impact speeds, or the material too soft)",
    UNSTABLE_STEP: ("dt exceeded the critical step (2/omega)(sqrt(1+zeta^2)-zeta) of a contact's normal spring (on m*) or sticking "
                    "tangential spring (on m_t, both centres and both spins) at its current stiffness and damping (unstable: "
                    "reduce dt, see jaxdem.stable_step)"),
    RUNAWAY_SPIN: ("a particle turned more than 0.1 rad in one step (|omega| dt > 0.1): its contact-point slip per step exceeds a "
                   "contact patch, so the tangential springs are not resolved (runaway spin: reduce dt, check the rolling and "
                   "tangential laws' stable steps, jaxdem.stable_step)"),
}


def describe(code: int) -> list[str]:
    """The messages for the bits set in ``code``."""
    return [msg for bit, msg in _MESSAGES.items() if code & bit]


class SimulationError(RuntimeError):
    """A run stopped on an error flag; ``step`` is the first step that set it, ``particle`` one
    particle that was non-finite or overlapping too deeply at that step (-1 if none)."""

    def __init__(self, code: int, step: int, particle: int = -1):
        self.code, self.step, self.particle = code, step, particle
        where = f"step {step}" + (f" (particle {particle})" if particle >= 0 else "")
        super().__init__(f"simulation stopped at {where}: " + "; ".join(describe(code)))
