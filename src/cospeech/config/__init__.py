"""Typed, frozen configuration with presets and dotted overrides.

``Config`` groups one frozen dataclass per part of the system.  Two presets
ship: ``tiny`` (CPU: tests, demo) and ``paper`` (the sizes of the paper,
§IV-C).  A config file (YAML or JSON) names a preset and overrides fields::

    preset: tiny
    denoiser: {width: 256}
    train: {epochs: 10}

and the CLI takes ``--set denoiser.width=256``.  Unknown keys, wrong types
and malformed overrides are :class:`~cospeech.errors.UserError`.

The package: :mod:`~cospeech.config.sections` (the dataclasses and presets),
:mod:`~cospeech.config.sampling` (the sampling defaults) and :mod:`~cospeech.config.overrides`
(preset, file and ``--set`` merged into a :class:`Config`); every public name is importable from here.
"""

from .overrides import build_config, config_from_dict, load_config_file, parse_number_list, parse_override
from .sampling import (DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_SMOOTH, DEFAULT_STEPS, JITTER_MATCH_FACTOR,
                       MATCH_SMOOTH, MATCH_SMOOTH_GRID, MODEL_SAMPLER, SAMPLERS, check_jitter_factor, check_share,
                       check_smoothing, ddim_eta_options,
                       sampling_choice)
from .sections import (MAX_SMOOTH, PRESETS, AdapterConfig, AudioEncoderConfig, Config, DenoiserConfig,
                       DiffusionConfig, DistillConfig, LoRAConfig, RefineConfig, StyleEncoderConfig, TrainConfig,
                       WarmupConfig, check_g_s_max_t, check_lowpass, check_smooth, preset)

__all__ = ["AdapterConfig", "AudioEncoderConfig", "Config", "DEFAULT_ETA", "DEFAULT_SAMPLER", "DEFAULT_SMOOTH",
           "DEFAULT_STEPS", "DenoiserConfig", "DiffusionConfig", "DistillConfig", "JITTER_MATCH_FACTOR", "LoRAConfig",
           "MATCH_SMOOTH", "MATCH_SMOOTH_GRID", "MAX_SMOOTH", "MODEL_SAMPLER", "PRESETS", "RefineConfig", "SAMPLERS", "StyleEncoderConfig", "TrainConfig",
           "WarmupConfig", "build_config", "check_g_s_max_t", "check_jitter_factor", "check_lowpass", "check_share",
           "check_smooth", "check_smoothing",
           "config_from_dict",
           "ddim_eta_options", "load_config_file", "parse_number_list", "parse_override", "preset",
           "sampling_choice"]
