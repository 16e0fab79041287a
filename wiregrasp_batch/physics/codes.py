"""The codes a world's verdict state holds, declared once for the host and the Warp kernels
(``lift_kernels`` uses these classes in its kernels as they are). Pure.

A world's ``code`` is :data:`UNDECIDED` while no failure rule has fired, then the failure's
:class:`Verdict`; its ``finish`` (:class:`Finish`) tells a world still running from one proven
steady or at the end of its lift. The final rules (``verdicts.final_verdicts``, kernel
``collect``) turn an undecided world into a success or a fall; results hold only the four
verdicts.
"""

from __future__ import annotations

import enum


class Verdict(enum.IntEnum):
    """A grasp's final verdict code, as stored in results (the same in the Warp kernels, the
    NumPy trackers and the MuJoCo C backend)."""

    SUCCESS = 0
    """No failure, and the part rose with the hooks (or was proven steady)."""
    FALL = 1
    """The part dropped below the wires by more than the fall threshold, or never rose."""
    TILT = 2
    """The part turned from its settled orientation by more than the tilt threshold."""
    UNSTABLE = 3
    """The simulation is not trustworthy for this world: NaN/Inf, runaway speed, part thrown
    above the wires, a contact or constraint buffer overflow, or penetration deeper than the
    wire is thick."""

    @property
    def label(self) -> str:
        """The verdict's name in results files and summaries ('success', 'fall', ...)."""
        return self.name.lower()


UNDECIDED = -1
"""A world's ``code`` while the lift runs and no failure rule has fired: never a final
verdict."""


class Finish(enum.IntEnum):
    """How far a world's grasp has come besides its failure code (``state`` field ``finish``)."""

    RUNNING = 0
    """Still lifting, its verdict open."""
    STEADY = 1
    """Decided a success by the early success rule (frozen from then on)."""
    ENDED = 2
    """Its lift's steps are done, undecided: the final rules judge it (Warp pool only)."""
