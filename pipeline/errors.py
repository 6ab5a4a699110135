"""The error types of walklib: one root, subclasses with fields.

Library code raises these; only ``pipeline.cli`` turns them into one-line messages and exit codes.
"""

from __future__ import annotations

from pathlib import Path


class WalklibError(Exception):
    """Root of every error walklib raises on purpose."""


class InputError(WalklibError):
    """A user's input file is unusable: names the file, the line or frame, the marker, and what is wrong."""

    def __init__(
        self,
        path: str | Path,
        reason: str,
        *,
        line: int | None = None,
        frame: int | None = None,
        marker: str | None = None,
    ) -> None:
        self.path = str(path)
        self.reason = reason
        self.line = line
        self.frame = frame
        self.marker = marker
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [self.path]
        if self.line is not None:
            parts.append(f"line {self.line}")
        if self.frame is not None:
            parts.append(f"frame {self.frame}")
        if self.marker is not None:
            parts.append(f"marker {self.marker}")
        return ": ".join(parts) + f": {self.reason}"


class ConfigError(WalklibError):
    """A configuration file is invalid: names the file, the key, and what is wrong."""

    def __init__(self, path: str | Path, key: str, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.key}: {self.reason}"


class TrialUnusable(WalklibError):
    """A trial is readable but cannot give trustworthy results for a stage (too few steps, turning...)."""

    def __init__(self, trial: str, stage: str, reason: str) -> None:
        self.trial = trial
        self.stage = stage
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.trial}: {self.stage}: {self.reason}"


class UnreachableError(WalklibError):
    """An inverse-kinematics target the robot's leg cannot reach."""

    def __init__(self, leg: str, distance_m: float, max_reach_m: float, index: int | None = None) -> None:
        self.leg = leg
        self.distance_m = distance_m
        self.max_reach_m = max_reach_m
        self.index = index
        super().__init__(str(self))

    def __str__(self) -> str:
        at = f" at sample {self.index}" if self.index is not None else ""
        return (
            f"leg {self.leg}: target{at} is {self.distance_m * 1000:.1f} mm from the hip, "
            f"the leg reaches at most {self.max_reach_m * 1000:.1f} mm"
        )


class LockedError(WalklibError):
    """Another walklib process holds the lock on an output folder."""
