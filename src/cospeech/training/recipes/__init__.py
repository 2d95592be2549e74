"""Training recipes: each builds a :class:`~cospeech.training.loop.Recipe` from a config and data.

* :mod:`.prior` -- the audio-conditioned diffusion prior (checkpoint kind ``"prior"``).
"""

from .prior import prior_dataset, prior_loss, prior_recipe, schedule_from_config

__all__ = ["prior_dataset", "prior_loss", "prior_recipe", "schedule_from_config"]
