"""Exposure gathering: complete when every camera delivered, or when a later frame shows it never will."""
import numpy as np
import pytest

from fusion.exposure import ExposureGatherer
from fusion.types import CameraObservation


def _obs(t, cam):
    return CameraObservation(t, cam, np.zeros((0, 2)))


def test_complete_when_every_camera_delivered():
    g = ExposureGatherer(2)
    assert g.add(_obs(1.0, 0)) is None
    e = g.add(_obs(1.0005, 1))
    assert [o.camera for o in e] == [0, 1]
    assert g.add(_obs(1.02, 0)) is None


def test_a_missing_camera_is_noticed_by_the_next_instant():
    g = ExposureGatherer(2, tol_s=0.002)
    g.add(_obs(1.0, 0))
    e = g.add(_obs(1.02, 0))  # camera 1 never came for t = 1.0
    assert [(o.t_s, o.camera) for o in e] == [(1.0, 0)]
    g.reset()
    g.add(_obs(2.0, 1))
    e = g.add(_obs(2.0, 1))  # the same camera twice: a new instant even at the same time stamp
    assert len(e) == 1
    e = g.add(_obs(2.0, 0))
    assert sorted(o.camera for o in e) == [0, 1]


def test_one_camera_rig_and_bad_arguments():
    g = ExposureGatherer(1)
    assert len(g.add(_obs(1.0, 0))) == 1
    with pytest.raises(ValueError):
        ExposureGatherer(0)
