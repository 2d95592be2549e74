"""Neural modules: audio encoder, Transformer denoiser, style encoders, adapter, LoRA, distilled student.

Nothing here imports :mod:`cospeech.data`; training loops live in
:mod:`cospeech.training`.
"""

from .adapter import StyleAdapter, build_adapter
from .audio_encoder import AudioEncoder
from .denoiser import Denoiser, StyleModulation, build_denoiser
from .lora import LoRALinear, apply_lora, lora_parameters, lora_state_dict
from .personalized import BranchFn, PersonalizedDenoiser, PersonalizedModel, build_personalized, freeze_prior
from .student import DistilledModel, GuidanceEmbedding, GuidanceHeads, GuidedStudent, StudentCondition, build_distilled
from .style_encoder import (AttentionStyleEncoder, GRUStyleEncoder, SpeakerClassifier, StyleEncoder,
                            StyleEncoding, TCNStyleEncoder, build_style_encoder)

__all__ = [
    "AttentionStyleEncoder", "AudioEncoder", "BranchFn", "Denoiser", "DistilledModel", "GRUStyleEncoder",
    "GuidanceEmbedding", "GuidanceHeads", "GuidedStudent", "StudentCondition", "LoRALinear", "build_distilled",
    "PersonalizedDenoiser", "PersonalizedModel", "SpeakerClassifier", "StyleAdapter", "StyleEncoder", "StyleEncoding",
    "StyleModulation", "TCNStyleEncoder", "apply_lora", "build_adapter", "build_denoiser", "build_personalized",
    "build_style_encoder", "freeze_prior", "lora_parameters", "lora_state_dict",
]
