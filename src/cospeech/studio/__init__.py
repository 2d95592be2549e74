"""``cospeech studio``: enroll, generate, compare and play from a browser (issue #21).

A single-page app served on the capture server's stack (Starlette + uvicorn,
one-time bearer token) over the whole toolkit: enroll people from a motion
file, a Quest take or a demo-world clip (a 9.6-s window the user moves on a
timeline); speech from a sound file, the microphone or the offline TTS;
generation window by window (server-sent events) for one person, two people
or a person against the prior, shown in an orbitable 3-D view next to the
retargeted NAO in sync with the audio; exports (motion .npz, BVH, NAO .json,
MP4); playing on a NAO or the virtual NAO with the reported joint angles; and
an evaluation report's tables and figures.

Modules: :mod:`.server` (:func:`make_studio_server`), :mod:`.app` (routes),
:mod:`.handlers` (:class:`Studio`, the API functions), :mod:`.engine` (the
model), :mod:`.jobs` (generation with progress events), :mod:`.inputs`
(upload checks), :mod:`.store` (the ``--data`` folder), :mod:`.robot`
(NAOqi playback), :mod:`.compare` (reports), ``static/`` (the page: plain
JavaScript, a self-written canvas 3-D view; nothing is fetched from the
internet).  Nothing below ``cospeech.studio`` is imported by the lower layers.
"""

from .server import make_studio_server

__all__ = ["make_studio_server"]
