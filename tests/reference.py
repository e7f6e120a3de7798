"""The seed's numbers (paper.json) for the tests.

tests/data/paper.json is a copy of the project's shared reference
(../shared/reference/paper.json), vendored so that the tests run (instead of
skipping) on a clone without the shared folder; test_vendored_copy_is_current
checks the copy against the shared file wherever that exists.
"""
import json
from pathlib import Path

VENDORED = Path(__file__).resolve().parent / "data" / "paper.json"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "reference" / "paper.json"


def load() -> dict:
    return json.loads(VENDORED.read_text())
