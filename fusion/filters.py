"""Names of the filters a tracker can run: defined here once (no imports, cheap for a CLI or the
settings to validate against). :data:`fusion.tracker.FILTER_CLASSES` maps them to classes."""

DIRECT_FILTERS: tuple[str, ...] = ("riekf", "liekf", "mekf")  # on the raw 2D blobs
FILTERS: tuple[str, ...] = (*DIRECT_FILTERS, "riekf-indirect", "optical")
DEFAULT_FILTER = "riekf"
