"""Benchmarks (issue "Real time on a CPU"): ``cospeech bench``.

What is measured, on this machine, with torch's thread count fixed:

* **generation latency** per 34-frame window for each model size (config
  presets ``paper``, ``tiny``) and sampler setting (DDPM-500, DDIM and
  DPM-Solver++ at several step counts), on the deployment path: a
  personalized model with a style vector, 3 guidance branches in one
  batched forward per step; real-time factor RTF = 2.0 s (the 30 frames a
  window adds at 15 Hz) / median seconds per window (:mod:`.latency`);
* **retargeting** one window to NAO's 8 arm joints and **enrollment**
  (144 frames -> style), milliseconds (:mod:`.latency`);
* **training throughput** of every recipe's loss (windows/s, forward +
  backward + Adam step on random batches, tiny preset) (:mod:`.training`);
* **quality** of each sampler setting against DDPM-500 (FGD, SRA, mean
  speed, beat consistency) on trained models and a corpus's test
  speakers, only when given (:mod:`.quality`).

:func:`run_benchmark` returns one dict; :func:`format_table` renders it and
:func:`write_json` writes it atomically (:mod:`.report`).  Settings and
their validation: :mod:`.settings`.  Weights are random except in the
quality section: latency and throughput depend on shapes, not values.
Timings are measurements, not guarantees: tests never assert them.
"""

from .report import format_table, write_json
from .settings import QUICK, RECIPES, SAMPLERS, SIZES, STEPS, BenchSettings, machine_info
from .suite import run_benchmark, stderr_say

__all__ = ["BenchSettings", "QUICK", "RECIPES", "SAMPLERS", "SIZES", "STEPS", "format_table", "machine_info",
           "run_benchmark", "stderr_say", "write_json"]
