"""The synthetic co-speech world: the embedded default corpus and test bed.

A population of virtual speakers with persistent, person-specific gesture
styles and voices, animated by speech (TTS audio) through joint-angle
forward kinematics on the 43-joint skeleton, recorded through three capture
domains (``mocap``, ``quest``, ``video``).  See :mod:`.build` for splits.
"""

from .build import WORLD_PRESETS, WorldPreset, make_world

__all__ = ["WORLD_PRESETS", "WorldPreset", "make_world"]
