"""docs/MODEL_CARD.md is generated from the JSON in docs/shipped/: regenerating it changes nothing."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_model_card_is_what_its_json_gives(tmp_path):
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs" / "shipped", docs / "shipped")
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "model_card.py"), "--docs", str(docs)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert (docs / "MODEL_CARD.md").read_text() == (ROOT / "docs" / "MODEL_CARD.md").read_text(), \
        "docs/MODEL_CARD.md is stale or edited by hand: run scripts/model_card.py"
