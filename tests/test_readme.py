"""The README is for users: short, and every command in it is a real command that runs.

Each ``cospeech ...`` line of its ``bash`` blocks is parsed by the real
command-line parser (so every subcommand and flag exists and takes the
values shown); the ones that run on the shipped models alone run end to end
here; the Python block runs as written, in a folder with the ``alice.npz``
it reads.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cospeech.cli import build_parser, main
from conftest import smooth_dirvec

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text()


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", TEXT, flags=re.S)


def commands() -> list[list[str]]:
    out = []
    for block in blocks("bash"):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("torchrun "):
                line = "cospeech " + line.split(" -m cospeech ", 1)[1]
            if line.startswith("cospeech "):
                out.append(shlex.split(line)[1:])
    return out


def test_the_readme_is_short_and_has_its_parts():
    assert len(TEXT.splitlines()) <= 200
    for heading in ("## Quickstart", "## Common tasks", "## Python API", "## Documentation"):
        assert heading in TEXT
    for link in re.findall(r"\]\(((?:docs)/[^)]+)\)", TEXT):
        assert (README.parent / link).is_file(), link
    assert "make demo" in blocks("bash")[0] and "make test" in blocks("bash")[0]


@pytest.mark.parametrize("argv", commands(), ids=lambda a: " ".join(a[:2]))
def test_every_readme_command_parses(argv):
    args = build_parser().parse_args(argv)
    assert callable(args.func)


def test_the_readme_commands_on_the_shipped_models_run(tmp_path, monkeypatch, capsys):
    from cospeech.io import save_motion

    monkeypatch.chdir(tmp_path)
    save_motion(tmp_path / "alice.npz", smooth_dirvec(160, seed=1))
    for argv in (["models", "list"], ["models", "verify"],
                 ["enroll", "alice.npz", "--out", "alice.style.npz"],
                 ["generate", "--text", "Nice to meet you.", "--voice", "en-gb-x-rp", "--style", "alice.style.npz",
                  "--out", "hi.npz", "--bvh", "hi.bvh", "--steps", "3", "--quiet"],
                 ["retarget", "hi.npz", "--out", "talk_nao.json"]):
        assert main(argv) == 0, argv
    assert (tmp_path / "hi.bvh").is_file() and (tmp_path / "talk_nao.json").is_file()


def test_the_python_example_runs(tmp_path):
    from cospeech.io import save_motion

    save_motion(tmp_path / "alice.npz", smooth_dirvec(160, seed=1))
    (code,) = blocks("python")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    shapes = re.findall(r"\((\d+), (\d+)\)", r.stdout)
    assert shapes[0][1] == "126" and shapes[1] == (shapes[0][0], "8")
    assert np.load(tmp_path / "hi.npz")["dirvec"].shape[1] == 126
