"""One-time migration of an original TED-Expressive lmdb to pickled values.

The original release wrote every value with ``pyarrow.serialize``, which
pyarrow 12 removed.  This standalone script (it imports nothing from
cospeech) runs under a Python that still has it — pyarrow 11.0.0 with
numpy < 2, e.g. a side venv::

    python3.11 -m venv side && side/bin/pip install pyarrow==11.0.0 "numpy<2" lmdb
    side/bin/python tedx_migrate.py SRC DST

(``cospeech data migrate-tedx SRC DST --venv side`` does both.)  Every
value is deserialised and re-written with ``pickle`` (protocol 4); values
that already are pickles are copied.  DST is written as ``DST.tmp`` and
renamed when complete, so it never exists half-written.  Prints
``migrated N`` last.
"""

import os
import pickle
import shutil
import sys


def migrate(src: str, dst: str, batch: int = 500) -> int:
    import lmdb
    import pyarrow

    if os.path.exists(dst):
        raise SystemExit(f"{dst} exists")
    tmp = dst + ".tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    data = os.path.join(src, "data.mdb") if os.path.isdir(src) else src
    map_size = max(2 * os.path.getsize(data), 1 << 30)
    s = lmdb.open(src, readonly=True, lock=False, subdir=os.path.isdir(src))
    d = lmdb.open(tmp, map_size=map_size)
    n = 0
    with s.begin() as rt:
        wt = d.begin(write=True)
        for key, value in rt.cursor():
            value = bytes(value)
            if not (value[:1] == b"\x80" and 2 <= value[1] <= 5):
                value = pickle.dumps(pyarrow.deserialize(value), protocol=4)
            wt.put(key, value)
            n += 1
            if n % batch == 0:
                wt.commit()
                wt = d.begin(write=True)
        wt.commit()
    d.sync()
    d.close()
    s.close()
    os.replace(tmp, dst)
    return n


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: tedx_migrate.py SRC DST")
    import warnings

    warnings.simplefilter("ignore")  # pyarrow.deserialize is deprecated in pyarrow 11
    print(f"migrated {migrate(sys.argv[1], sys.argv[2])}")
