"""Sizes of the demo pipeline: the shipped-model demo, the full retraining, the quick CI run.

``full`` (``cospeech demo``) evaluates the models shipped with the package
on the unseen people of a world (any ``--seed``), with no training.
``retrain`` (``cospeech demo --retrain``) trains every model from scratch
with the shipped models' recipe (:data:`SHIPPED_RECIPE`, the one in
``scripts/train_shipped.sh``) on the full ``demo`` world.  ``quick`` shrinks
every stage (a smaller world, narrower models, a few epochs, 2 seeds, short
evaluation spans) but runs every one of them, training included, so CI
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
    #: recipe -> its :class:`~cospeech.training.runs.RunOptions` fields (e.g. ``{"max_steps": 700}``)
    train_args: dict = field(default_factory=dict)
    #: evaluate the models shipped with the package instead of training (stage 2)
    shipped: bool = False
    seeds: int = 5
    #: the reverse process of the videos, the g_s tuning and the evaluation (the package default)
    sampler: str = DEFAULT_SAMPLER
    steps: int = DEFAULT_STEPS[DEFAULT_SAMPLER]
    eta: float = DEFAULT_ETA[DEFAULT_SAMPLER]
    max_eval_seconds: float = 12.0
    sections: str = "main,tts,sweep,robot"
    #: the g_s values of the evaluation's sweep; None: around the model's operating point
    #: (:func:`cospeech.eval.protocol.sweep_around`)
    sweep: tuple[float, ...] | None = None
    #: ``--set`` overrides of the refinement runs only (g_s is chosen on the world's ``val`` people, whom
    #: no model sees, so refinement keeps every held-in identity)
    refine_overrides: tuple[str, ...] = ()
    #: g_s grid and seeds of the operating-point search (``cospeech tune-guidance --grid --seeds``;
    #: the sampler above is used)
    tune_grid: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    tune_seeds: int = 2
    #: g_a chosen with g_s from these values (``--g-a-grid``; None keeps the run's g_a), and the
    #: human-scale bound of the choice (``--scale-tolerance``; None: the paper's rule alone)
    tune_g_a_grid: tuple[float, ...] | None = None
    tune_scale_tolerance: float | None = None
    #: the speech-coupling bound of the choice (``--coupling-floor``; None: none)
    tune_coupling_floor: float | None = None
    #: the jitter bound of the choice (``--jitter-ceiling``; None: none)
    tune_jitter_ceiling: float | None = None
    #: the ``val`` people of the worlds ``seed + k`` (k in this) join the choice (``--also-data``)
    tune_worlds: tuple[int, ...] = ()
    #: cap on each validation person's speech in the choice (``--max-eval-seconds``; None: the whole clip)
    tune_max_eval_seconds: float | None = None
    video_seconds: float = 10.0


QUICK_WORLD = WorldPreset(name="quick", encoder_video=12, encoder_clips=2, encoder_seconds=10.0,
                          prior_speakers=4, prior_clips=2, prior_seconds=20.0,
                          test_mocap=3, test_quest=3, test_clips=2, test_seconds=16.0, val_mocap=3, val_quest=0)

#: The people the shipped-model demo needs: the unseen test people of the ``demo`` world (the same people:
#: each one is drawn from its own seed), and none of its training identities.
TEST_PEOPLE = WorldPreset(name="demo-test", encoder_video=0, encoder_clips=0, encoder_seconds=10.0,
                          prior_speakers=0, prior_clips=0, prior_seconds=30.0, val_mocap=0, val_quest=0)

#: The validation people of a world (split ``val``, mocap), and nobody else: the same people as the ``demo``
#: world's of the same seed, for the choice of the operating point on several worlds.
VAL_PEOPLE = WorldPreset(name="demo-val", encoder_video=0, encoder_clips=0, encoder_seconds=10.0,
                         prior_speakers=0, prior_clips=0, prior_seconds=30.0, test_mocap=0, test_quest=0,
                         val_quest=0)

#: The shipped models' recipe: run options per model (``cospeech train --max-steps``), as
#: ``scripts/train_shipped.sh`` ran them.
#: The shipped prior is the run's raw weights (its EMA copy, decay 0.999, moved half as much on the
#: validation people at the same validation loss), which is what a run without EMA trains.
SHIPPED_RECIPE = {
    "prior": {"max_steps": 9000},
    "refine": {"max_steps": 1000},
}
#: The refinement's ``--set`` overrides: an EMA of its weights (its raw snapshots swing from one to the next).
SHIPPED_REFINE_OVERRIDES = ("train.ema=0.995",)

#: The shipped models' ``cospeech tune-guidance`` options: g_a chosen with g_s on the ``val`` people of
#: three worlds (the training world's and those of seeds +1 and +2), at human-scale motion (arm amplitude
#: and speed within +-25 % of theirs) that keeps >= 0.7 x their speech-motion correlation and at most 2 x
#: their jitter share, 12 s of speech each (as the evaluation).
SHIPPED_TUNING = {"tune_grid": (2.0, 3.0, 4.0, 5.0, 6.0), "tune_g_a_grid": (2.5, 3.0, 3.5),
                  "tune_scale_tolerance": 0.25, "tune_coupling_floor": 0.7, "tune_jitter_ceiling": 2.0,
                  "tune_seeds": 2,
                  "tune_max_eval_seconds": 12.0, "tune_worlds": (1, 2)}

#: ``cospeech demo``: the shipped models on a world's unseen people.
FULL = DemoSettings(name="full", world=TEST_PEOPLE, model_overrides=(), shipped=True, seeds=5,
                    max_eval_seconds=12.0)

#: ``cospeech demo --retrain``: every model trained from scratch with the shipped recipe on the ``demo`` world.
RETRAIN = DemoSettings(
    name="retrain", world="demo", model_overrides=(),
    epochs={"prior": 100000, "encoder": 20, "refine": 100000, "fgd": 10, "judge": 20, "judge_robot": 20,
            "lora": 60},
    train_args=SHIPPED_RECIPE, refine_overrides=SHIPPED_REFINE_OVERRIDES, seeds=5, max_eval_seconds=12.0,
    **SHIPPED_TUNING)

QUICK = DemoSettings(
    name="quick", world=QUICK_WORLD,
    model_overrides=("denoiser.width=48", "denoiser.depth=2", "denoiser.heads=2",
                     "style.hidden=48", "style.mid=32", "style.heads=2", "audio.channels=8"),
    epochs={"prior": 3, "encoder": 3, "refine": 2, "fgd": 2, "judge": 2, "judge_robot": 2, "lora": 2},
    seeds=2, steps=3, max_eval_seconds=6.0, video_seconds=4.0,
    tune_grid=(2.0, 6.0), tune_seeds=1, sweep=(4.0, 5.0, 6.0, 7.0))
