"""The `cospeech` command: help everywhere, one-line errors, exit codes."""

import subprocess
import sys

import pytest

from cospeech.cli import COMMANDS, build_parser, main


def _subcommand_paths():
    parser = build_parser()
    paths = []

    def walk(p, prefix):
        for action in p._actions:
            if action.__class__.__name__ == "_SubParsersAction":
                for name, sub in action.choices.items():
                    paths.append(prefix + [name])
                    walk(sub, prefix + [name])
    walk(parser, [])
    return paths


def test_every_listed_command_exists():
    names = {p[0] for p in _subcommand_paths()}
    assert names == set(COMMANDS)


@pytest.mark.parametrize("path", _subcommand_paths(), ids=lambda p: " ".join(p))
def test_help_everywhere(path, capsys):
    with pytest.raises(SystemExit) as e:
        main(path + ["--help"])
    assert e.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_usage_errors_are_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["no-such-command"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


def test_user_error_one_line_and_debug_traceback(tmp_path):
    cmd = [sys.executable, "-m", "cospeech", "render", str(tmp_path / "missing.npz"),
           "--out", str(tmp_path / "x.mp4")]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.npz" in lines[0] and "Traceback" not in r.stderr
    r = subprocess.run(cmd[:3] + ["--debug"] + cmd[3:], capture_output=True, text=True)
    assert r.returncode != 0 and "Traceback" in r.stderr
    assert not (tmp_path / "x.mp4").exists()


def test_version(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert "cospeech" in capsys.readouterr().out


def test_a_closed_pipe_ends_the_command_quietly():
    """``cospeech models info model | head -1``: the reader closes the pipe before the JSON is written; the
    command stops with 141 (128 + SIGPIPE) and no traceback instead of a BrokenPipeError."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "from cospeech.cli import entrypoint; entrypoint()", "models",
                          "info", "model"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before anything is written
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141 and "Traceback" not in err, err
