"""Training recipes: each builds a :class:`~cospeech.training.loop.Recipe` from a config and data.

* :mod:`.prior` -- the audio-conditioned diffusion prior (checkpoint kind ``"prior"``).
* :mod:`.encoder` -- CE speaker-classification warm-up of E_φ (kind ``"encoder"``),
  validation accuracy and unseen-speaker prototype identification.
* :mod:`.refine` -- joint refinement of E_φ + style adapter with the prior frozen
  (kind ``"personalized"``), with cross-recording reference windows.
* :mod:`.lora` -- the per-user LoRA baseline on the prior (kind ``"lora"``).
* :mod:`.fgd` -- the FGD motion autoencoder on real motion (kind ``"fgd"``).
* :mod:`.judge` -- SRA judges on held-in identities, human or NAO robot space (kind ``"judge"``).
* :mod:`.distill`, :mod:`.distill_progressive`, :mod:`.distill_match` -- the distilled sampler's student
  (kind ``"distilled"``): guidance distillation, progressive step distillation, the distributional stage.
"""

from .encoder import (SpeakerWindows, ValidationLog, encoder_config, encoder_loss, encoder_recipe,
                      evaluate_classifier, prototype_identification, speaker_windows)
from .lora import enrollment_dataset, lora_config, lora_recipe, train_lora_speakers
from .prior import prior_dataset, prior_loss, prior_recipe
from .refine import ReferenceWindowDataset, refine_config, refine_loss, refine_recipe, with_prior_sections
from .fgd import fgd_config, fgd_dataset, fgd_loss, fgd_recipe
from .judge import JudgeData, RobotWindows, judge_config, judge_identification, judge_recipe, judge_windows

__all__ = ["ReferenceWindowDataset", "SpeakerWindows", "ValidationLog", "encoder_config", "encoder_loss",
           "encoder_recipe", "enrollment_dataset", "evaluate_classifier", "lora_config", "lora_recipe",
           "prior_dataset", "prior_loss", "prior_recipe", "prototype_identification", "refine_config",
           "refine_loss", "refine_recipe", "speaker_windows", "train_lora_speakers",
           "with_prior_sections"]
__all__ += ["JudgeData", "RobotWindows", "fgd_config", "fgd_dataset", "fgd_loss", "fgd_recipe", "judge_config",
            "judge_identification", "judge_recipe", "judge_windows"]
