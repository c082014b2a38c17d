"""guider-viz: GUIDER manipulation-phase intent inference on ROS 2 recordings."""

__version__ = "0.1.0"
