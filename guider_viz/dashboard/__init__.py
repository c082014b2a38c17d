"""The viser dashboard: trials replayed in 3D on a scrubbable timeline, overlays, labelling."""
