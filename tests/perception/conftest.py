"""Shared, session-scoped synthetic rows and data sets (rendering is the slow part of these tests)."""

from __future__ import annotations

import pytest

from bonnbot_opt.perception.dataset import write_dataset
from bonnbot_opt.perception.synth import RowConfig, generate_row


@pytest.fixture(scope="session")
def corn_row():
    return generate_row(RowConfig(length_m=3.0, seed=5, crop="corn"))


@pytest.fixture(scope="session")
def beet_row():
    return generate_row(RowConfig(length_m=3.0, seed=5, crop="sugar_beet"))


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory):
    row = generate_row(RowConfig(length_m=1.5, seed=2, crop="sugar_beet"))
    root = tmp_path_factory.mktemp("sb20")
    return write_dataset(row, root, "beet_s2", max_frames=24), row
