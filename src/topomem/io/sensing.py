"""Which sensors reach the memory: `--sensors camera|camera+laser`.

With `camera` the frames handed to the memory carry no scan: no scan odometry, no likelihood field
of laser hits, no laser features. The default is what the source has. `with_sensors(source,
sensors)` wraps a `Source` so that its frames are stripped of their scans before anything reads
them, and records what the frames carried (`SensorUse.name`, saved as `sensors` in metrics.json).
"""

from __future__ import annotations

import dataclasses

SENSORS = ("camera", "camera+laser")


def check_sensors(sensors: str | None) -> str | None:
    """None (what the source has) or one of SENSORS; ValueError otherwise."""
    if sensors is not None and sensors not in SENSORS:
        raise ValueError(f"sensors must be one of {', '.join(SENSORS)}, got {sensors!r}")
    return sensors


def check_features(sensors: str | None, features: str) -> None:
    """A camera-only run computes no laser features."""
    if sensors == "camera" and features in ("laser", "both"):
        raise ValueError(f"--features {features} reads the laser, and --sensors camera passes no scan: "
                         "use --features camera or auto")


def named(image: bool, laser: bool) -> str:
    """What a frame carries, as `sensors` names it."""
    if image and laser:
        return "camera+laser"
    if image:
        return "camera"
    return "laser" if laser else "none"


class SensorUse:
    """Frames through the sensors asked for: `strip(frame)` drops the scan when `sensors` is
    camera; `name` is what the frames that went through carried (None before the first)."""

    def __init__(self, sensors: str | None = None):
        self.sensors = check_sensors(sensors)
        self.name: str | None = None

    @property
    def laser(self) -> bool:
        """Whether scans may pass."""
        return self.sensors != "camera"

    def strip(self, frame):
        if self.sensors == "camera":
            if frame.image is None:
                raise ValueError("--sensors camera: this source has no camera images")
            if frame.laser is not None:
                frame = dataclasses.replace(frame, laser=None)
        if self.name is None:
            self.name = named(frame.image is not None, frame.laser is not None)
        return frame

    def frames(self, it):
        for fr in it:
            yield self.strip(fr)


def with_sensors(source, sensors: str | None):
    """(a Source whose frames went through `SensorUse(sensors)`, the SensorUse)."""
    use = SensorUse(sensors)
    return dataclasses.replace(source, frames=lambda: use.frames(source.frames())), use
