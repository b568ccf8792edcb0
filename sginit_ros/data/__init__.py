"""Frame sources (one adapter per file), the synthetic world and data writers."""
from sginit_ros.data.frame import DataError, Frame, resize_frame

__all__ = ["DataError", "Frame", "resize_frame"]
