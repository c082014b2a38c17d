"""GUIDER's results out to other viewers: an MCAP for Foxglove / Lichtblick, an RRD for Rerun.

``guider-viz export REC --out OUT.mcap`` (or ``--format rerun --out OUT.rrd``) replays and scores the
recording's steps as ``evaluate`` does and writes them beside the recording's own data.
"""
