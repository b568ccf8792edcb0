"""sginit_ros: monocular dense visual odometry initialised from self-supervised priors."""
__version__ = "0.1.0"
