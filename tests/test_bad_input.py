"""The bad-input corpus (``tests/data/bad_input``) at the command line: every case exits 2 with exactly one
stderr line naming its field, prints no traceback and no warning, and leaves an existing output file untouched.

Most cases run in this process through :func:`bonnbot_opt.cli.main` (fast); a few run as real subprocesses
so that the installed entry point, the interpreter's own stderr and the exit code are checked too.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from bonnbot_opt.cli import main

DATA = Path(__file__).parent / "data" / "bad_input"
CASES = json.loads((DATA / "cases.json").read_text(encoding="utf-8"))
SENTINEL = b"an existing output: must survive a refused command\n"
SUBPROCESS = {"plan weed_x_bigint", "simulate config_nested_5000", "sweep --scheduler tcp://h:notaport"}


def _argv(case: dict, tmp_path: Path) -> tuple[list[str], list[Path]]:
    """The case's argv with ``{data}`` and ``{out}`` filled in, and the output files created beforehand."""
    out = tmp_path / "existing_output"
    argv, outputs = [], []
    for a in case["argv"]:
        a = a.replace("{data}", str(DATA))
        if "{out}" in a:
            a = a.replace("{out}", str(out))
            Path(a).write_bytes(SENTINEL)
            outputs.append(Path(a))
        argv.append(a)
    return argv, outputs


def _check(case: dict, rc: int, err: str, outputs: list[Path], tmp_path: Path) -> None:
    lines = err.splitlines()
    assert rc == 2, (case["name"], rc, err)
    assert len(lines) == 1, (case["name"], lines)
    assert "Traceback" not in err
    assert lines[0].startswith("bonnbot-opt"), lines
    assert f"{case['field']}" in lines[0], (case["name"], lines[0])
    assert len(lines[0]) < 400, lines[0]
    for p in outputs:
        assert p.read_bytes() == SENTINEL, f"{case['name']}: {p} was changed"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in outputs), "files left behind"


def test_corpus_is_what_the_generator_writes(tmp_path: Path) -> None:
    """The committed corpus is generated: regenerating it gives the same files."""
    sys.path.insert(0, str(DATA))
    try:
        import generate
    finally:
        sys.path.remove(str(DATA))
    generate.write(tmp_path)
    committed = {p.name: p.read_bytes() for p in DATA.iterdir() if p.is_file() and p.name != "generate.py"}
    fresh = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert committed == fresh
    assert len(CASES) >= 60


@pytest.mark.parametrize("case", [c for c in CASES if c["name"] not in SUBPROCESS], ids=lambda c: c["name"])
def test_bad_input_in_process(case: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv, outputs = _argv(case, tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse
            rc = int(exc.code or 0)
    cap = capsys.readouterr()
    assert not caught, [str(w.message) for w in caught]
    _check(case, rc, cap.err, outputs, tmp_path)


@pytest.mark.parametrize("case", [c for c in CASES if c["name"] in SUBPROCESS], ids=lambda c: c["name"])
def test_bad_input_subprocess(case: dict, tmp_path: Path) -> None:
    argv, outputs = _argv(case, tmp_path)
    proc = subprocess.run([sys.executable, "-m", "bonnbot_opt.cli", *argv], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    _check(case, proc.returncode, proc.stderr, outputs, tmp_path)
