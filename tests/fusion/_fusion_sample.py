"""Test helper: the independent sample recording ``shared/samples/freehand-20s.bin`` as filter inputs.

Decoding goes through the project's decoder (:func:`sensor.decoder.decode_bytes`) and
the one rig conversion (:func:`pipeline.inputs.to_inputs`), so the filter sees the
same inputs as a replay would.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.types import CameraObservation, ImuSample


def read_inputs(path: Path, rig) -> list[ImuSample | CameraObservation]:
    from pipeline.inputs import to_inputs
    from sensor.decoder import decode_bytes

    frames, stats = decode_bytes(Path(path).read_bytes())
    assert stats.dropped_total == 0, stats.to_dict()
    return to_inputs(frames, rig)


def read_truth(path: Path) -> dict[str, np.ndarray]:
    arr = np.loadtxt(path, delimiter=",", skiprows=1)
    return {"t_s": arr[:, 0], "p_C": arr[:, 1:4], "q_BC": arr[:, 4:8], "v_C": arr[:, 8:11],
            "a_b": arr[:, 11:14], "w_b": arr[:, 14:17]}
