"""The command line as the tests drive it: a command's code and output, and the one-line
error every user mistake must get (no traceback, no usage text)."""

from __future__ import annotations

from engagerl.cli import main


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, *fragments: str) -> str:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and "usage:" not in err
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]
