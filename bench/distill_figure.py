"""Quality against forwards per window (issue #20): the teacher's samplers and the distilled student.

    .venv/bin/python bench/distill_figure.py BAR.json OUT.png

BAR.json: ``bench/distill_bar.py``'s rows (validation people).  Forwards per window count network
rows: a teacher step evaluates 3 guidance branches, a student step 1 (DDPM: 500 steps).  Panels:
SRA, FGD, and arm amplitude, speed, jitter share and speech–motion r as ratios to the teacher's
DDPM-500, with the two-sided bar (±10 %, ±3 SRA points, jitter <= 1.5x) shaded.
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def forwards(row) -> int:
    steps = 500 if row["sampler"] == "ddpm" else int(row["steps"])
    return steps * (1 if row.get("kind") == "distilled" else 3)


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.splitlines()[2].strip(), file=sys.stderr)
        return 2
    rows = json.load(open(sys.argv[1]))
    ref = next(r for r in rows if r["sampler"] == "ddpm")
    panels = (("sra", "SRA (points vs DDPM-500)", lambda r: 100 * (r["sra"] - ref["sra"]), (-3, 3)),
              ("fgd", "FGD / DDPM-500", lambda r: r["fgd"] / ref["fgd"], (0.9, 1.1)),
              ("arm_amplitude", "arm amplitude / DDPM-500", lambda r: r["arm_amplitude"] / ref["arm_amplitude"],
               (0.9, 1.1)),
              ("speed", "speed / DDPM-500", lambda r: r["speed"] / ref["speed"], (0.9, 1.1)),
              ("jitter", "jitter / DDPM-500", lambda r: r["jitter"] / ref["jitter"], (0, 1.5)),
              ("coupling_r", "speech r / DDPM-500", lambda r: r["coupling_r"] / ref["coupling_r"], (0.9, 1.1)))
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.5))
    for ax, (key, label, f, band) in zip(axes.flat, panels):
        ax.axhspan(*band, color="0.9", zorder=0)
        for r in rows:
            student = r.get("kind") == "distilled"
            ax.scatter(forwards(r), f(r), marker="o" if student else "s", color="C0" if student else "C1", zorder=3)
            ax.annotate(r["name"].replace("teacher ", "T ").replace("student ", "S "), (forwards(r), f(r)),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("network rows per window (log)", fontsize=8)
    fig.suptitle("validation people: teacher samplers (squares) and the distilled student (circles); "
                 "grey: the two-sided bar", fontsize=9)
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)
    print(f"wrote {sys.argv[2]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
