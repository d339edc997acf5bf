"""A fresh clone's tests need nothing outside the repository (no sibling fixture folder beside it)."""

from __future__ import annotations

from pathlib import Path

import conftest

REPO = Path(__file__).resolve().parents[1]
# Spelled in pieces so that this checker does not itself match the patterns it forbids.
_NAME = "sha" + "red"
FORBIDDEN = (f"{_NAME}/golden", f"../{_NAME}", f'"{_NAME}"', f"'{_NAME}'")


def test_fixtures_are_inside_the_repository():
    assert conftest.GOLDEN_DIR.resolve().is_relative_to(REPO)
    for name, _ in conftest.CASES:
        assert (conftest.GOLDEN_DIR / name).is_file(), name


def test_no_source_or_test_refers_to_a_folder_beside_the_checkout():
    offenders = []
    for folder in ("src", "tests", "tools"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix not in (".py", ".sh", ".toml", ".cfg") or path.name == Path(__file__).name:
                continue
            text = path.read_text(encoding="utf-8", errors="replace")
            offenders += [f"{path.relative_to(REPO)}: {word}" for word in FORBIDDEN if word in text]
    for path in (REPO / "pyproject.toml", REPO / "hubconf.py", REPO / ".ci" / "run"):
        text = path.read_text(encoding="utf-8", errors="replace")
        offenders += [f"{path.relative_to(REPO)}: {word}" for word in FORBIDDEN if word in text]
    assert offenders == []
