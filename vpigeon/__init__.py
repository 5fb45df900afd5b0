"""vpigeon: a real-time virtual-pigeon stimulus rig driven by a CRBM learned from mocap.

This small package holds only what every other package shares: the project
version, the error hierarchy and the ``vpigeon`` command-line dispatcher.
"""

__version__ = "0.1.0"
