"""Folders of the repository that the harness reads by default (built-in scenes, studies, references)."""

from pathlib import Path

#: Root of the repository (the folder holding ``scenes/`` and ``renders/``).
REPO_ROOT = Path(__file__).resolve().parents[1]

#: Built-in studies.
STUDIES_DIR = REPO_ROOT / "scenes" / "studies"

#: Committed reference pairs and their score bounds.
REFERENCE_DIR = REPO_ROOT / "renders" / "reference"
