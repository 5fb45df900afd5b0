"""The project's one error hierarchy.

Every error carries a ``hint``: one sentence that tells the user what to do.
The CLI prints ``error: <message>`` and ``hint: <hint>`` and exits with code 2,
never a traceback, for any :class:`VPigeonError`.
"""

from __future__ import annotations


class VPigeonError(Exception):
    """Base class of every error vpigeon raises on purpose.

    Parameters
    ----------
    message : str
        What went wrong, naming the file, key, frame or device involved.
    hint : str, optional
        What the user should do about it.
    """

    default_hint = "see the README for usage"

    def __init__(self, message: str, hint: str | None = None):
        super().__init__(message)
        self.hint = hint or self.default_hint


class DataFormatError(VPigeonError):
    """A mocap or container file is malformed (names the file and line or frame)."""

    default_hint = "check the file is complete and in the format its extension says"


class ConfigError(VPigeonError):
    """A rig configuration value is missing or invalid (names the key)."""

    default_hint = "fix the named key in the rig TOML file (see docs/example-rig.toml)"


class ModelError(VPigeonError):
    """Training or inference failed (e.g. NaN guard, bad shapes, bad model file)."""

    default_hint = "check the model directory, or retrain with a smaller learning rate"


class BundleError(VPigeonError):
    """An exported runtime bundle is missing, corrupt or incompatible."""

    default_hint = "re-export the bundle with `vpigeon export` and run `vpigeon bundle check`"


class DeviceError(VPigeonError):
    """The sync device or its transport failed."""

    default_hint = "check the cable and the URL (`vpigeon device list`), then retry"


class RenderError(VPigeonError):
    """The OpenGL render target could not be created or used."""

    default_hint = "install Mesa EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"


class CalibrationError(VPigeonError):
    """A calibration file or measurement is unusable or belongs to another display."""

    default_hint = "re-run the matching `vpigeon calibrate` step on this monitor"


class SessionError(VPigeonError):
    """A session log is missing, corrupt, or does not replay."""

    default_hint = "check the session path; `vpigeon session summary` lists what it holds"


class OutputPathError(VPigeonError):
    """An output file or folder cannot be written (names the path; raised before any work)."""

    default_hint = "choose a path in a folder you can write to (missing folders are created)"


class TrackingError(VPigeonError):
    """The motion-capture tracking input cannot be opened or delivers unusable data (names the URL)."""

    default_hint = "check tracking.url in the rig config and that the mocap stream is running"
