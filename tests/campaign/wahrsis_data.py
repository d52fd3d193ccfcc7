"""Paths of the WAHRSIS campaign and its images, and the fixtures the campaign tests share."""

import copy
import pathlib
import tomllib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
CAMPAIGN = REPO / "scenes" / "campaigns" / "wahrsis.toml"
SMALL = REPO / "tests" / "data" / "wahrsis"
FULL = REPO / ".." / "shared" / "real" / "wahrsis"


def wahrsis_root() -> pathlib.Path:
    """The full-size originals where the shared folder is present, else the downscaled copies."""
    return FULL if (FULL / "wahrsis3").is_dir() else SMALL


@pytest.fixture
def campaign_dict():
    return copy.deepcopy(tomllib.loads(CAMPAIGN.read_text()))


@pytest.fixture
def small_root():
    return SMALL
