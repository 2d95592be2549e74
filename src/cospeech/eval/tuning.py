"""Choose the style-guidance operating point g_s of a personalized run: the work of ``cospeech tune-guidance``.

:func:`tune_guidance` scores the run's validation people (the corpus's
``val`` split, else the identities refinement left out) at every g_s of a
grid and at g_s = 0, picks g_s with the paper's rule
(:mod:`cospeech.eval.operating_point`) and writes a copy of the run with
that g_s as its default (:mod:`cospeech.eval.tuned_run`).  With a ``g_a_grid``
the audio guidance g_a is chosen with it (:func:`~.operating_point.choose_pair`),
a ``scale_tolerance`` keeps the choice at human-scale motion, a ``coupling_floor`` keeps it
following the speech and a ``jitter_ceiling`` keeps its jitter near the real motion's.  ``also_data``
adds the ``val`` people of other corpora (other worlds) to the choice
(:func:`~.operating_point.choose_across`).  The ``test`` split is never read.
Called by the CLI and by the demo pipeline.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from ..errors import UserError


def tune_guidance(model, data, out, *, fgd, judge, robot_judge=None, grid, seeds: int = 2,
                  sampler: str, steps: int | None, eta: float, max_eval_seconds: float | None = None,
                  g_a_grid=None, scale_tolerance: float | None = None, coupling_floor: float | None = None,
                  jitter_ceiling: float | None = None, also_data=(), guidance_lowpass: float | None = None,
                  say: Callable[[str], None] = lambda m: None) -> dict:
    """Tune g_s of the personalized run ``model`` on the corpus ``data``; write the tuned run to ``out``.

    ``fgd`` / ``judge`` / ``robot_judge``: the FGD autoencoder and the
    human / robot SRA judge runs (``robot_judge`` optional); ``grid``: the
    g_s values (distinct, > 0); ``seeds``: generation seeds 0..seeds-1;
    ``max_eval_seconds``: cap on each person's speech (None: the whole last
    clip).  ``g_a_grid``: g_a values to choose from with g_s (None: keep
    the run's); ``scale_tolerance``: the human-scale bound τ of the rule; ``coupling_floor``: its
    speech-coupling bound κ; ``jitter_ceiling``: its jitter bound ν.  ``also_data``: more corpora whose
    ``val`` people join the choice (each needs >= 2 of them; their curves are recorded under ``"worlds"``).  ``guidance_lowpass``: σ in
    frames of the low-pass guidance to choose (g_a, g_s) under, written into the tuned run's config
    (None: the run's own).
    ``say``: progress lines.  Returns ``{"g_a", "g_s", "row" (the chosen
    point of the curve), "previous_g_a", "previous_g_s", "seconds"}``.
    """
    from ..data.corpus import Corpus
    from .conditions import load_net
    from .operating_point import VAL_DOMAIN, VAL_SPLIT, choose_across, guidance_curve, validation_people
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
    sets = {str(data): validation_people(corpus, held_out, max_eval_seconds=max_eval_seconds)}
    for other in also_data:
        c = Corpus(other)
        if str(other) in sets:
            raise UserError(f"--also-data {other}: that corpus is already in the choice")
        if len(c.speakers(split=VAL_SPLIT, domain=VAL_DOMAIN)) < 2:
            raise UserError(f"--also-data {other}: needs >= 2 '{VAL_DOMAIN}' people in split '{VAL_SPLIT}'")
        sets[str(other)] = validation_people(c, max_eval_seconds=max_eval_seconds)
    speakers = [p.name for p in sets[str(data)].people]
    lowpass = net.info.config.diffusion.guidance_lowpass if guidance_lowpass is None else float(guidance_lowpass)
    cfg = EvalConfig(seeds=tuple(range(seeds)), sampler=sampler, steps=steps, eta=eta, guidance_lowpass=lowpass)
    run_g_a = net.info.config.diffusion.g_a
    g_as = [run_g_a] if g_a_grid is None else [float(a) for a in g_a_grid]
    say(f"{sum(len(ts.people) for ts in sets.values())} validation people in {len(sets)} corpora, g_s in "
        + ", ".join(f"{g:g}" for g in grid)
        + (f", g_a in {', '.join(f'{a:g}' for a in g_as)}" if g_a_grid is not None else "") + f", {seeds} seed(s)")
    scorer, human = FGDScorer(fgd), Judge(judge, space="human")
    robot = Judge(robot_judge, space="robot") if robot_judge else None
    worlds = {}
    for name, ts in sets.items():
        curves = worlds[name] = {}
        for a in g_as:
            tag = (f"{Path(name).name} " if len(sets) > 1 else "") + (f"g_a={a:g} " if g_a_grid is not None else "")
            curves[a] = guidance_curve(net, ts, fgd=scorer, judge=human, robot_judge=robot, grid=grid, cfg=cfg,
                                       g_a=a, tick=lambda m, tag=tag: say(tag + m))
    g_a, g_s = choose_across(list(worlds.values()), scale_tolerance=scale_tolerance, coupling_floor=coupling_floor,
                             jitter_ceiling=jitter_ceiling)
    curves = worlds[str(data)]
    settings = {"grid": list(grid), "seeds": seeds, "sampler": sampler, "steps": steps, "eta": eta,
                "g_a": g_a, "g_a_grid": None if g_a_grid is None else g_as, "scale_tolerance": scale_tolerance,
                "coupling_floor": coupling_floor, "jitter_ceiling": jitter_ceiling,
                "also_data": [str(d) for d in also_data],
                "max_eval_seconds": max_eval_seconds, "guidance_lowpass": lowpass,
                "smooth": cfg.smooth, "jitter_factor": cfg.jitter_factor,  # each person's windows: matched smoothing
                "seconds": round(time.time() - t0, 1)}
    others = None if g_a_grid is None else {f"{a:g}": c for a, c in curves.items() if a != g_a}
    extra = {name: {"speakers": [p.name for p in sets[name].people],
                    "curves": {f"{a:g}": c for a, c in w.items()}} for name, w in worlds.items() if name != str(data)}
    write_tuned_run(model, Path(out), g_s=g_s, g_a=None if g_a_grid is None else g_a, curve=curves[g_a],
                    other_curves=others, speakers=speakers, settings=settings, other_worlds=extra,
                    guidance_lowpass=lowpass)
    return {"g_a": g_a, "g_s": g_s, "row": curves[g_a]["points"][f"{g_s:g}"], "previous_g_a": run_g_a,
            "previous_g_s": net.info.config.diffusion.g_s, "seconds": time.time() - t0}

__all__ = ["tune_guidance"]
