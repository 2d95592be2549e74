"""Sizes of the demo pipeline: the full CPU demo and the quick CI run.

``quick`` shrinks every stage (a smaller world, narrower models, a few
epochs, 2 seeds, short evaluation spans) but runs every one of them, so CI
keeps the whole path from world to report working.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..config import DEFAULT_ETA, DEFAULT_SAMPLER, DEFAULT_STEPS
from ..data.world import WorldPreset


@dataclass(frozen=True, kw_only=True)
class DemoSettings:
    name: str
    world: str | WorldPreset
    #: ``--set`` overrides shared by every model (prior and personalized must agree).
    model_overrides: tuple[str, ...]
    epochs: dict = field(default_factory=dict)  # recipe -> epochs
    seeds: int = 5
    #: the reverse process of the videos, the g_s tuning and the evaluation (the package default)
    sampler: str = DEFAULT_SAMPLER
    steps: int = DEFAULT_STEPS[DEFAULT_SAMPLER]
    eta: float = DEFAULT_ETA[DEFAULT_SAMPLER]
    max_eval_seconds: float = 12.0
    sections: str = "main,tts,sweep,robot"
    #: ``--set`` overrides of the refinement runs only (g_s is chosen on the world's ``val`` people, whom
    #: no model sees, so refinement keeps every held-in identity)
    refine_overrides: tuple[str, ...] = ()
    #: ``cospeech tune-guidance`` options (the sampler options above are added)
    tune_args: tuple[str, ...] = ("--grid", "1,2,3,4,5,6,7", "--seeds", "2")
    video_seconds: float = 10.0


QUICK_WORLD = WorldPreset(name="quick", encoder_video=12, encoder_clips=2, encoder_seconds=10.0,
                          prior_speakers=4, prior_clips=2, prior_seconds=20.0,
                          test_mocap=3, test_quest=3, test_clips=2, test_seconds=16.0, val_mocap=3, val_quest=0)

#: The full demo: the ``demo`` world (tiny + 120 video identities: 3.5x the held-in motion of tiny, so
#: the held-in recipes run fewer epochs for about the same number of steps as on tiny).
FULL = DemoSettings(
    name="full", world="demo", model_overrides=(),
    epochs={"prior": 40, "encoder": 12, "refine": 8, "fgd": 10, "judge": 10, "judge_robot": 10, "lora": 60},
    seeds=5, max_eval_seconds=12.0)

QUICK = DemoSettings(
    name="quick", world=QUICK_WORLD,
    model_overrides=("denoiser.width=48", "denoiser.depth=2", "denoiser.heads=2",
                     "style.hidden=48", "style.mid=32", "style.heads=2", "audio.channels=8"),
    epochs={"prior": 3, "encoder": 3, "refine": 2, "fgd": 2, "judge": 2, "judge_robot": 2, "lora": 2},
    seeds=2, steps=3, max_eval_seconds=6.0, video_seconds=4.0,
    tune_args=("--grid", "2,6", "--seeds", "1"))
