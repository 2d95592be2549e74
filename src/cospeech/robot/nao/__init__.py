"""The NAO robot itself: its arm model and the NAOqi client that plays trajectories.

* :mod:`.model` — :data:`NAO`: URDF joint limits, link offsets and forward
  kinematics of the 8 arm joints (radians, metres);
* :mod:`.windows` — :class:`TrajectoryWindow`: a trajectory cut into the
  2.27-s windows the player streams, and their checks;
* :mod:`.session` — connecting to NAOqi (``tcp://`` / ``tcps://``, login);
* :mod:`.report` — :class:`PlayReport`: per-window timing of a played utterance;
* :mod:`.player` — :class:`NaoPlayer`: streams windows and speech to a robot.

The public names of :mod:`.player` are re-exported here.
"""

from .player import (BLEND_S, LIMIT_TOL, MIN_MOVE_S, PREPARE_SPEED, RESYNC_SPEED_FRACTION, REST_POSE, REST_SPEED,
                     SEND_LEAD_S, TCP_PORT, TLS_PORT, WINDOW_FRAMES, WINDOW_S, NaoPlayer, PlayReport, RobotError,
                     TrajectoryWindow, WindowTiming, blend_in, check_window, check_windows, connect, move_duration,
                     normalize_url, play_trajectory, resync_window, split_trajectory)

__all__ = ["BLEND_S", "LIMIT_TOL", "MIN_MOVE_S", "PREPARE_SPEED", "RESYNC_SPEED_FRACTION", "REST_POSE", "REST_SPEED",
           "SEND_LEAD_S", "TCP_PORT", "TLS_PORT", "WINDOW_FRAMES", "WINDOW_S", "NaoPlayer", "PlayReport",
           "RobotError", "TrajectoryWindow", "WindowTiming", "check_window", "check_windows", "connect",
           "blend_in", "move_duration", "normalize_url", "play_trajectory", "resync_window",
           "split_trajectory"]
