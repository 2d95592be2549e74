"""Source adapters: real datasets → the corpus format (``cospeech data prepare``).

Each adapter is a module ``cospeech.data.sources.<name>`` exposing

* ``prepare_<name>(root, out, ...) -> PrepareReport`` — the Python API;
* ``register(prepare_subparsers)`` — adds ``cospeech data prepare <name>``.

All of them convert in parallel processes through
:func:`cospeech.data.sources.pipeline.run_prepare`: resumable (a second run
skips the source items already in the corpus), every failed item reported
with its reason and skipped, the corpus committed atomically in batches so
it is never partial.  An adapter lists its items as
:class:`~cospeech.data.sources.pipeline.Unit` (a resume key + a picklable
payload), gives a module-level ``convert(unit) -> [CorpusWriter.add kwargs]``
that raises :class:`~cospeech.errors.UserError` for a bad item, and uses
:mod:`cospeech.data.sources.common` for companion files, the motion/audio
length rule, word timings and the shared command-line options.

Sources: ``beat`` (BEAT BVH + wav), ``trinity`` (Trinity / GENEA 2020 BVH +
wav), ``tedx`` (TED-Expressive lmdb).
"""

from __future__ import annotations

import importlib

#: Adapters that ``cospeech data prepare`` offers, in help order.
PREPARE_SOURCES = ("beat", "trinity", "tedx", "quest")


def load_source(name: str):
    """The adapter module ``cospeech.data.sources.<name>``."""
    return importlib.import_module(f"{__name__}.{name}")
