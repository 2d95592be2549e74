"""Corpus format, windows, synthetic world and source adapters (paper §IV-A).

The public names: :class:`Corpus` (read a corpus), :class:`CorpusWriter` (write one), :class:`Clip`
and :class:`CorpusError`; the synthetic world is :mod:`cospeech.data.world`, the training windows
:class:`cospeech.data.windows.WindowDataset` (torch).
"""

from .corpus import Clip, Corpus
from .corpus_format import CorpusError
from .corpus_writer import CorpusWriter

__all__ = ["Clip", "Corpus", "CorpusError", "CorpusWriter"]
