"""How much memory a wizard session holds after some minutes of live data (the measurement behind
``wizard_max_data_s``): the session's own code path (:meth:`WizardSession._feed`) fed with the
simulator's decoded frames as fast as it takes them, measured with ``tracemalloc``."""
from __future__ import annotations

import gc
import tracemalloc
from collections.abc import Iterator

from calib_wizard.steps import make_wizard
from rig.io import default_rig
from sensor.decoder import Decoder
from server.hub import Channel
from server.wizards.catalog import WIZARD_INFO
from server.wizards.session import SessionLimits, WizardSession
from sim.sensor_unit import SensorUnitSim


def sim_frames(seconds: float, scenario: str = "static", seed: int = 1, block_s: float = 10.0) -> Iterator[list]:
    """Decoded wire frames of ``seconds`` of the simulator, in blocks of ``block_s`` (bounded memory)."""
    rig = default_rig()
    sim = SensorUnitSim(rig, scenario, seed)
    dec = Decoder()
    done = 0.0
    chunks = sim.chunks(None)
    buf: list[bytes] = []
    t_end = None
    for ch in chunks:
        t_s, data = ch[0], ch[1]
        if t_end is None:
            t_end = t_s + block_s
        buf.append(data)
        if t_s >= t_end:
            yield dec.feed(b"".join(buf))
            buf, t_end = [], None
            done += block_s
            if done >= seconds:
                return


def session_memory(kind: str = "gyro", minutes: float = 10.0, limits: SessionLimits | None = None) -> dict:
    """Feed ``minutes`` of frames to one session; ``{"frames", "held", "full", "bytes", "bytes_per_frame"}``."""
    rig = default_rig()
    info = WIZARD_INFO[kind]
    channel = Channel("frames", lambda f: "", lambda f: f.t_s)  # not attached: nothing is published
    gc.collect()
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    wizard = make_wizard(kind, rig, **dict(info.defaults))
    s = WizardSession(f"{kind}-000000", info, wizard, index=None, options=dict(info.defaults), frame_channel=channel,
                      active_state=lambda: ({}, None), limits=limits)
    n = 0
    gen = sim_frames(minutes * 60.0)
    for frames in gen:
        n += len(frames)
        for i in range(0, len(frames), 250):  # what the feeder hands over in 50 ms at 4x speed
            s._feed(frames[i:i + 250])
    del frames
    gen.close()  # the simulator and the last block of frames are not the session's
    gc.collect()
    held = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    out = {"kind": kind, "minutes": minutes, "frames": n, "held_frames": s.items_fed, "full": s.full,
           "bytes": held, "bytes_per_frame": held / max(1, s.items_fed)}
    s.close()
    return out


if __name__ == "__main__":  # python -m bench.wizard_memory [minutes]
    import sys

    m = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    for lim in (SessionLimits(), SessionLimits(max_data_s=300.0)):
        r = session_memory("gyro", m, lim)
        print(f"{r['minutes']:g} min of frames ({r['frames']}), limit {lim.max_data_s:g} s: holds "
              f"{r['held_frames']} frames, {r['bytes'] / 2**20:.1f} MiB ({r['bytes_per_frame']:.0f} B/frame)"
              f"{'; ' + r['full'] if r['full'] else ''}")
