"""The README's example test ("Testing your own code against exact solutions") runs as it is printed there."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _example_source() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Testing your own code against exact solutions", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the README section must hold exactly one python example"
    return blocks[0]


def test_the_readme_example_runs_and_its_tests_pass() -> None:
    namespace: dict = {}
    exec(compile(_example_source(), str(README), "exec"), namespace)
    tests = [fn for name, fn in namespace.items() if name.startswith("test_") and callable(fn)]
    assert len(tests) == 2
    for fn in tests:
        fn()
