"""dar_control: the AIFO-FTSMC core (no ROS imports)."""
__version__ = "0.1.0"
