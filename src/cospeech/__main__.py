"""``python -m cospeech`` is the ``cospeech`` command."""

from .cli import entrypoint

entrypoint()
