"""Writing a personalized run with its chosen operating point (``cospeech tune-guidance``).

``OUT/`` (assembled in a temp directory next to it, then renamed; an existing
``OUT`` is replaced only once the new one is complete)::

    OUT/model.safetensors   the source run's weights, bit for bit; config.diffusion.g_s (and g_a,
                            when it was chosen too) = the choice;
                            extra["operating_point"] = the curve, the rule's choice, the identities
    OUT/config.json         the config (human-readable copy)
    OUT/guidance.json       the curve and the choice
    OUT/guidance.png        SRA (human, robot) and FGD against g_s, prior dashed, choice marked

Everything that reads a run's g_s (``generate``, ``robot play``,
``evaluate``) then uses the chosen value without flags.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import checkpoint as ckpt
from ..errors import UserError
from ..io import atomic_dir


def plot_curve(curve: dict, chosen: float, path: Path) -> None:
    """SRA and FGD against g_s (validation identities), the prior's values dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gs = sorted(curve["points"], key=float)
    x = [float(g) for g in gs]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    for key, label, colour in (("sra", "human-space SRA", "C0"), ("robot_sra", "robot-space SRA", "C1")):
        if key not in curve["prior"]:
            continue
        a.plot(x, [100 * np.mean(curve["points"][g][key]) for g in gs], "o-", color=colour, label=label)
        a.axhline(100 * np.mean(curve["prior"][key]), color=colour, ls="--", lw=1, label=f"prior, {label[:5]}")
    a.axhline(100 * curve["chance"], color="grey", ls=":", lw=1, label="chance")
    a.set(xlabel="g_s", ylabel="SRA (%)", title="identity on validation people")
    b.plot(x, [np.mean(curve["points"][g]["fgd"]) for g in gs], "o-", color="C2", label="FGD")
    b.axhline(np.mean(curve["prior"]["fgd"]), color="C2", ls="--", lw=1, label="prior FGD")
    b.set(xlabel="g_s", ylabel="FGD", title="motion quality")
    for ax in (a, b):
        ax.axvline(chosen, color="k", lw=0.8, alpha=0.5)
        ax.legend(fontsize=7)
    at = f"g_a = {curve['g_a']:g}, " if "g_a" in curve else ""
    fig.suptitle(f"operating point {at}g_s = {chosen:g} (held-out identities, mean over seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_tuned_run(source, out: str | Path, *, g_s: float, curve: dict, speakers: list[str],
                    settings: dict, g_a: float | None = None, other_curves: dict | None = None,
                    other_worlds: dict | None = None, guidance_lowpass: float | None = None) -> Path:
    """Copy the personalized run ``source`` to ``out`` with ``diffusion.g_s = g_s`` (see the module doc).

    ``g_a``: also set ``diffusion.g_a`` (None keeps the run's); ``curve`` is the chosen g_a's
    :func:`~.operating_point.guidance_curve`, ``other_curves`` ``{"<g_a>": curve}`` the other g_a tried;
    ``other_worlds`` ``{corpus: {"speakers", "curves": {"<g_a>": curve}}}`` the other corpora of the choice;
    ``guidance_lowpass``: also set ``diffusion.guidance_lowpass`` (None keeps the run's).
    """
    sd, info = ckpt.load_state(source)
    if info.kind != "personalized":
        raise UserError(f"{info.path}: tune-guidance needs a 'personalized' run, this one is {info.kind!r}")
    out = Path(out)
    if not out.parent.exists():
        raise UserError(f"output directory does not exist: {out.parent}")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    d = info.config.diffusion
    cfg = replace(info.config, diffusion=replace(d, g_s=float(g_s), g_a=d.g_a if g_a is None else float(g_a),
                                                 guidance_lowpass=d.guidance_lowpass if guidance_lowpass is None
                                                 else float(guidance_lowpass)))
    record = {"g_s": float(g_s), "previous_g_s": float(d.g_s), "speakers": list(speakers),
              "curve": curve, "settings": settings, "source": str(info.path), "source_fingerprint": info.fingerprint}
    if other_worlds:
        record["worlds"] = other_worlds
    if g_a is not None:
        record.update(g_a=float(g_a), previous_g_a=float(d.g_a), other_curves=other_curves or {})
    with atomic_dir(out, existing="replace") as tmp:
        ckpt.save(tmp / "model.safetensors", sd, kind=info.kind, cfg=cfg,
                  extra={**info.extra, "operating_point": record}, state=info.state, mean_dir_vec=info.mean_dir_vec)
        (tmp / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        (tmp / "guidance.json").write_text(json.dumps(record, indent=2))
        plot_curve(curve, float(g_s), tmp / "guidance.png")
    return out
