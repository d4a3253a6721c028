"""Shared fixtures: the shipped robot parameters and model. At the suite's start, numba caches built from
other kernel sources than today's are deleted (:func:`anycontact.compile.clear_stale_caches`)."""

from __future__ import annotations

import os

import pytest

from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams, load_robot_params
from anycontact.compile import clear_stale_caches

if not os.environ.get("ANYCONTACT_KEEP_KERNEL_CACHES"):
    # a kernel edited since its numba cache was built must not run from that cache (see anycontact.compile)
    clear_stale_caches()


@pytest.fixture(scope="session")
def params() -> RobotParams:
    return load_robot_params("lwr4")


@pytest.fixture()
def model(params: RobotParams) -> LwrModel:
    return LwrModel(params)
