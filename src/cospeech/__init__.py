"""cospeech: training-free personalization of robot co-speech gestures.

Implements "Co-Speech with You" (Ding et al.): a frozen audio-conditioned
diffusion prior, an identity-trained style encoder with zero-initialised
style adapters, one-pass enrollment from 9.6 s of motion, composite
guidance, and NAO retargeting.  See README.md for the map from paper
sections to modules.
"""

__version__ = "0.1.0"

#: Motion frame rate used everywhere inside the toolkit (Hz).
FPS = 15
#: Audio sample rate used everywhere inside the toolkit (Hz).
SAMPLE_RATE = 16000


def __getattr__(name):
    # the short API, imported on first use so that `import cospeech` stays light (no torch)
    if name in ("GesturePipeline", "Generation"):
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'cospeech' has no attribute {name!r}")
