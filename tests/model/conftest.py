
import numpy as np
import pytest

from plc_ctrl.model.kinematics import ChainGeometry
from plc_ctrl.model.workspace import build_workspace


@pytest.fixture(scope="session")
def arm5():
    return ChainGeometry.paper_arm(5, tool_mm=[0.0, 0.0, 5.0])


@pytest.fixture(scope="session")
def ws5(arm5):
    return build_workspace(arm5)


@pytest.fixture(scope="session")
def arm6():
    return ChainGeometry.paper_arm(6, name="arm6")


@pytest.fixture(scope="session")
def ws6(arm6):
    return build_workspace(arm6)


def deg(*a):
    return np.radians(np.array(a, dtype=float))
