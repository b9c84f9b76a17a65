"""The rotation conventions of :mod:`rotations.so3` under the name the filters have always used
(``from fusion import so3``); one definition, in :mod:`rotations.so3` (no project imports)."""
from rotations.so3 import *  # noqa: F401,F403 - re-export: the one implementation lives there
