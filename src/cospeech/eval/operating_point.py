"""The style-guidance operating point g_s, chosen on held-out validation identities.

The paper fixes g_s = 6 from a sweep over {4, 5, 6, 7} on its test sets.
Here g_s is chosen before any test speaker is looked at, on validation
people: the ``mocap`` people of the corpus's ``val`` split (:data:`VAL_SPLIT`,
held out of every training split: no model saw them), laid out like the
test people (:func:`validation_people`).  A corpus without a ``val`` split
falls back to identities of the held-in ``encoder`` split that refinement
left out (``refine.val_speakers``; who they are is
:func:`cospeech.data.holdout.validation_speakers`, recorded in the run's
``extra["val_speakers"]``); the judges and the FGD autoencoder did see
those, which only makes their recognition easier.

**Validation set.**  For each validation identity (clips in corpus order):
enrollment = frames [0, 144) of the first clip, prototypes = every clip but
the last, evaluation = the last clip (speech and real motion).  With the two
10-s clips of the synthetic world the enrollment lies inside the prototype
clip (there is no room for three disjoint parts); prototype and evaluation
windows stay disjoint.

**Rule** (:func:`choose`): the paper's -- highest SRA while FGD stays at or
below the frozen prior's -- with SRA the mean of the human-space and the
NAO robot-space rate, because the robot is what the toolkit drives.  Ties go
to the smaller g_s (closer to the prior).  When no g_s keeps the FGD, the
one with the lowest FGD.  Without a robot judge, human SRA alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .. import FPS
from ..data.holdout import VAL_SPLIT as HELD_IN_SPLIT
from ..errors import UserError
from ..timebase import ENROLL_FRAMES, WINDOW
from .conditions import Net, Space, enroll_styles, fgd_of, generate_for
from .protocol import EvalConfig, Span, TestSet, build_test_set, person_from_spans, windows_of
from .scorers import FGDScorer, Judge

#: the corpus split of the validation people (held out of every training split)
VAL_SPLIT = "val"
#: their capture domain (the main table's)
VAL_DOMAIN = "mocap"

#: g_s values tried by default (the paper's sweep, widened downwards: small models over-steer sooner)
GRID = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)


def validation_people(corpus, held_out: Sequence[str] = (), *,
                      max_eval_seconds: float | None = None) -> TestSet:
    """The validation :class:`TestSet`: the ``val``/``mocap`` people, partitioned like the test
    people (:func:`~.protocol.build_test_set`), or, for a corpus without them, ``held_out`` (a run's
    ``extra["val_speakers"]``) by :func:`validation_set`.  Never reads the ``test`` split."""
    if corpus.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN):
        ts = build_test_set(corpus, VAL_DOMAIN, split=VAL_SPLIT, max_eval_seconds=max_eval_seconds)
        if len(ts.people) < 2:
            raise UserError(f"{corpus.path}: guidance validation needs >= 2 people in split {VAL_SPLIT!r}")
        return TestSet("validation", ts.people)
    return validation_set(corpus, held_out, max_eval_seconds=max_eval_seconds)


def validation_set(corpus, speakers: Sequence[str], *, split: str = HELD_IN_SPLIT,
                   max_eval_seconds: float | None = None) -> TestSet:
    """A :class:`TestSet` of ``speakers`` (>= 2, each with >= 2 clips in ``split``)."""
    if len(speakers) < 2:
        raise UserError(f"guidance validation needs >= 2 held-out identities, got {len(speakers)} "
                        "(refine with refine.val_speakers >= 2)")
    cap = None if max_eval_seconds is None else int(math.floor(max_eval_seconds * FPS))
    people = []
    for name in speakers:
        entries = corpus.select(split=split, speaker=name)
        if len(entries) < 2 or entries[0]["n_frames"] < ENROLL_FRAMES:
            raise UserError(f"validation identity {name}: needs >= 2 clips in split {split!r} and a first clip "
                            f"of >= {ENROLL_FRAMES} frames")
        last = entries[-1]
        stop = last["n_frames"] if cap is None else min(last["n_frames"], cap)
        if stop < WINDOW:
            raise UserError(f"validation identity {name}: evaluation clip {last['id']} is under one window")
        people.append(person_from_spans(corpus, name, Span(entries[0]["id"], 0, ENROLL_FRAMES),
                                        [Span(e["id"], 0, e["n_frames"]) for e in entries[:-1]],
                                        [Span(last["id"], 0, stop)]))
    return TestSet("validation", people)


def guidance_curve(net: Net, ts: TestSet, *, fgd: FGDScorer, judge: Judge, robot_judge: Judge | None,
                   grid: Sequence[float] = GRID, cfg: EvalConfig, g_a: float,
                   tick: Callable[[str], None] | None = None) -> dict:
    """Per-seed SRA (human, robot) and FGD of the prior (g_s = 0) and of every g_s of ``grid``.

    Returns ``{"prior": {"sra", "robot_sra", "fgd"}, "points": {"<g>": {...}}, "chance": 1/|C|}``,
    each value a list over ``cfg.seeds`` (``robot_sra`` absent without a robot judge).
    """
    stride = cfg.stride
    spaces = {"sra": Space(judge, ts, stride=stride)}
    if robot_judge is not None:
        spaces["robot_sra"] = Space(robot_judge, ts, stride=stride)
    real = fgd.latents(np.concatenate([p.eval_windows(stride) for p in ts.people]))
    styles = enroll_styles(net, ts)
    out = {"chance": ts.chance, "prior": None, "points": {}}
    for g in (0.0, *grid):
        row: dict[str, list[float]] = {k: [] for k in (*spaces, "fgd")}
        for seed in cfg.seeds:
            seqs = [generate_for(net, p.eval_audio, style=styles[i] if g else None, g_a=g_a, g_s=g, cfg=cfg,
                                 seed=seed)[0] for i, p in enumerate(ts.people)]
            for k, sp in spaces.items():
                row[k].append(sp.score(sp.embed_sequences(seqs))["sra"])
            row["fgd"].append(fgd_of(fgd, real, [windows_of(s, stride) for s in seqs]))
        if g:
            out["points"][f"{g:g}"] = row
        else:
            out["prior"] = row
        if tick is not None:
            tick(f"g_s={g:g}: " + ", ".join(f"{k} {np.mean(v):.3g}" for k, v in row.items()))
    return out


def score_of(row: dict) -> float:
    """The rule's SRA of one point: mean over seeds of the mean of human and (if present) robot SRA."""
    keys = [k for k in ("sra", "robot_sra") if k in row]
    return float(np.mean([np.mean(row[k]) for k in keys]))


def choose(curve: dict) -> float:
    """The operating point of a :func:`guidance_curve` result (see the module doc's rule)."""
    points = {float(g): row for g, row in curve["points"].items()}
    if not points:
        raise UserError("no g_s to choose from")
    limit = float(np.mean(curve["prior"]["fgd"]))
    keep = [g for g, r in points.items() if np.mean(r["fgd"]) <= limit]
    if not keep:
        return min(points, key=lambda g: (np.mean(points[g]["fgd"]), g))
    return min(keep, key=lambda g: (-score_of(points[g]), g))
