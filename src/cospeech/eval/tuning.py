"""Choose the style-guidance operating point g_s of a personalized run: the work of ``cospeech tune-guidance``.

:func:`tune_guidance` scores the run's validation people (the corpus's
``val`` split, else the identities refinement left out) at every g_s of a
grid and at g_s = 0, picks g_s with the paper's rule
(:mod:`cospeech.eval.operating_point`) and writes a copy of the run with
that g_s as its default (:mod:`cospeech.eval.tuned_run`).  The ``test``
split is never read.  Called by the CLI and by the demo pipeline.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from ..errors import UserError


def tune_guidance(model, data, out, *, fgd, judge, robot_judge=None, grid, seeds: int = 2,
                  sampler: str, steps: int | None, eta: float, max_eval_seconds: float | None = None,
                  say: Callable[[str], None] = lambda m: None) -> dict:
    """Tune g_s of the personalized run ``model`` on the corpus ``data``; write the tuned run to ``out``.

    ``fgd`` / ``judge`` / ``robot_judge``: the FGD autoencoder and the
    human / robot SRA judge runs (``robot_judge`` optional); ``grid``: the
    g_s values (distinct, > 0); ``seeds``: generation seeds 0..seeds-1;
    ``max_eval_seconds``: cap on each person's speech (None: the whole last
    clip).  ``say``: progress lines.  Returns ``{"g_s", "row" (the chosen
    point of the curve), "previous_g_s", "seconds"}``.
    """
    from ..data.corpus import Corpus
    from .conditions import load_net
    from .operating_point import VAL_DOMAIN, VAL_SPLIT, choose, guidance_curve, validation_people
    from .protocol import EvalConfig
    from .scorers import FGDScorer, Judge
    from .tuned_run import write_tuned_run

    grid = tuple(grid)
    t0 = time.time()
    net = load_net(model, ("personalized",), "--model")
    corpus = Corpus(data)
    held_out = list(net.info.extra.get("val_speakers") or [])
    if len(held_out) < 2 and len(corpus.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN)) < 2:
        raise UserError(f"--model {model}: {data} has no '{VAL_SPLIT}' people and the run was refined with "
                        f"{len(held_out)} held-out identities; refine with --set refine.val_speakers=N (N >= 2)")
    ts = validation_people(corpus, held_out, max_eval_seconds=max_eval_seconds)
    speakers = [p.name for p in ts.people]
    cfg = EvalConfig(seeds=tuple(range(seeds)), sampler=sampler, steps=steps, eta=eta)
    g_a = net.info.config.diffusion.g_a
    say(f"{len(speakers)} validation people, g_s in {', '.join(f'{g:g}' for g in grid)}, {seeds} seed(s)")
    curve = guidance_curve(net, ts, fgd=FGDScorer(fgd), judge=Judge(judge, space="human"),
                           robot_judge=Judge(robot_judge, space="robot") if robot_judge else None,
                           grid=grid, cfg=cfg, g_a=g_a, tick=say)
    g_s = choose(curve)
    settings = {"grid": list(grid), "seeds": seeds, "sampler": sampler, "steps": steps, "eta": eta,
                "g_a": g_a, "max_eval_seconds": max_eval_seconds, "seconds": round(time.time() - t0, 1)}
    write_tuned_run(model, Path(out), g_s=g_s, curve=curve, speakers=speakers, settings=settings)
    return {"g_s": g_s, "row": curve["points"][f"{g_s:g}"], "previous_g_s": net.info.config.diffusion.g_s,
            "seconds": time.time() - t0}


__all__ = ["tune_guidance"]
