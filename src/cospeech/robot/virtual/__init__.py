"""A virtual NAO: a real NAOqi (``qi``) peer that validates and records every command.

* :mod:`.robot` — :class:`VirtualNao` (state, services registration,
  recording) and :func:`serve`;
* :mod:`.services` — the qi services it registers (``ALMotion``, ...);
* :mod:`.checks` — command validation (joint names, limits, speeds);
* :mod:`.tasks` — the motion-task scheduler.

The public names of :mod:`.robot` are re-exported here.
"""

from .robot import CHAINS, DEFAULT_LISTEN, INITIAL_POSE, JOINTS, POSTURES, CommandRejected, VirtualNao, serve

__all__ = ["CHAINS", "DEFAULT_LISTEN", "INITIAL_POSE", "JOINTS", "POSTURES", "CommandRejected",
           "VirtualNao", "serve"]
