"""A fleet of consoles and re-processing at scale: batch replays on Dask (:mod:`fleet.batch`).

``fleet`` sits above ``pipeline`` (the replay) and ``bench`` (the scoring conventions); nothing
below imports it. Dask/distributed come with the ``fleet`` extra (``pip install 'oitrack[fleet]'``).
"""
