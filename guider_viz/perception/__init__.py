"""GUIDER's static perception pipeline F_static."""
