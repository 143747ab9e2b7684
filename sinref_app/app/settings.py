"""The operator app's settings: one typed JSON file (device URLs, safety limits, last project folder).

Format (``schema = "sinref.app_settings"``, ``version = 1``)::

    {"schema": "sinref.app_settings", "version": 1,
     "camera_url": "sim://", "robot_url": "sim://", "gripper_url": "sim://",
     "limits": {"workspace_lo_m": [x, y, z], "workspace_hi_m": [x, y, z],
                "max_linear_speed_m_s": 0.25, "move_speed_m_s": 0.2},
     "estimator": "geometric", "last_project": "/path/or/null", "live_period_s": 1.0}

Lengths in metres, speeds in m/s, the workspace box in the robot base frame. Writes are atomic
(:mod:`sinref_app.io.atomic`). :func:`load_settings` never fails on a bad file: a missing file
gives the defaults; an unreadable or invalid one is kept beside it as ``NAME.corrupt-<stamp>``
and the defaults come back together with a message saying so (the app shows it once).
The default location is ``$SINREF_APP_SETTINGS`` or ``~/.config/sinref/app.json``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from sinref_app.errors import CorruptFileError
from sinref_app.io.atomic import atomic_write_json

SCHEMA = "sinref.app_settings"
VERSION = 1

#: the simulated cell's workspace (base frame, metres): the table in front of the arm, the tool
#: never below 5 mm above the table top (the same box the headless demo uses)
DEFAULT_WORKSPACE_LO = (0.15, -0.55, 0.005)
DEFAULT_WORKSPACE_HI = (0.9, 0.55, 0.8)


@dataclass(frozen=True)
class LimitSettings:
    """Safety limits the app applies through :class:`sinref_app.drivers.safety.SafeRobot`."""

    workspace_lo_m: tuple[float, float, float] = DEFAULT_WORKSPACE_LO
    workspace_hi_m: tuple[float, float, float] = DEFAULT_WORKSPACE_HI
    max_linear_speed_m_s: float = 0.25  # ISO 10218 reduced speed
    move_speed_m_s: float = 0.2  # what the app's own moves ask for (below the cap)

    def validate(self) -> None:
        lo, hi = self.workspace_lo_m, self.workspace_hi_m
        if len(lo) != 3 or len(hi) != 3:
            raise ValueError("workspace corners need three coordinates each")
        if not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"workspace lo {list(lo)} must be below hi {list(hi)} on every axis")
        if not 0 < self.max_linear_speed_m_s <= 0.25:
            raise ValueError(f"max_linear_speed_m_s must be in (0, 0.25] (reduced speed), got {self.max_linear_speed_m_s}")
        if not 0 < self.move_speed_m_s <= self.max_linear_speed_m_s:
            raise ValueError(f"move_speed_m_s must be in (0, max_linear_speed_m_s], got {self.move_speed_m_s}")

    def safety_limits(self, tool_points=((0.0, 0.0, 0.0),)):
        """The :class:`~sinref_app.drivers.safety.SafetyLimits` these settings stand for."""
        from sinref_app.drivers.safety import Box, SafetyLimits

        return SafetyLimits(workspace=Box(tuple(self.workspace_lo_m), tuple(self.workspace_hi_m), "cell"),
                            max_linear_speed=self.max_linear_speed_m_s, tool_points=tuple(tool_points))


@dataclass(frozen=True)
class AppSettings:
    """Everything the app remembers between runs (see module docstring)."""

    camera_url: str = "sim://"
    robot_url: str = "sim://"
    gripper_url: str = "sim://"
    limits: LimitSettings = field(default_factory=LimitSettings)
    estimator: str = "geometric"
    last_project: str | None = None
    live_period_s: float = 1.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        from sinref_app.drivers.registry import device_kinds

        for kind, url in (("camera", self.camera_url), ("robot", self.robot_url), ("gripper", self.gripper_url)):
            if not isinstance(url, str) or not url:
                raise ValueError(f"{kind}_url must be a device URL, got {url!r}")
            try:
                kinds = device_kinds(url)
            except Exception as e:  # DeviceUrlError: say which field
                raise ValueError(f"{kind}_url: {e}") from e
            if kind not in kinds:
                raise ValueError(f"{kind}_url {url!r} does not name a {kind} backend")
        self.limits.validate()
        if not isinstance(self.estimator, str) or not self.estimator:
            raise ValueError(f"estimator must be a name, got {self.estimator!r}")
        if self.last_project is not None and not isinstance(self.last_project, str):
            raise ValueError(f"last_project must be a folder path or null, got {self.last_project!r}")
        if not 0.05 <= float(self.live_period_s) <= 60:
            raise ValueError(f"live_period_s must be in [0.05, 60] s, got {self.live_period_s}")

    def with_(self, **changes: Any) -> "AppSettings":
        return replace(self, **changes)

    def to_json(self) -> dict:
        d = asdict(self)
        d["limits"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["limits"].items()}
        return {"schema": SCHEMA, "version": VERSION, **d}

    @classmethod
    def from_json(cls, d: Any) -> "AppSettings":
        """Build and validate settings from a loaded JSON object; ``ValueError`` on anything wrong."""
        if not isinstance(d, dict):
            raise ValueError("settings must be a JSON object")
        if d.get("schema") != SCHEMA:
            raise ValueError(f"schema is {d.get('schema')!r}, expected {SCHEMA!r}")
        if d.get("version") != VERSION:
            raise ValueError(f"unsupported settings version {d.get('version')!r} (this build reads {VERSION})")
        known = {"schema", "version", "camera_url", "robot_url", "gripper_url", "limits", "estimator",
                 "last_project", "live_period_s"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown settings {unknown}")
        lim = d.get("limits", {})
        if not isinstance(lim, dict):
            raise ValueError("limits must be a JSON object")
        lim_known = set(LimitSettings.__dataclass_fields__)
        if set(lim) - lim_known:
            raise ValueError(f"unknown limits {sorted(set(lim) - lim_known)}")
        try:
            values: dict[str, Any] = {k: (tuple(float(x) for x in v) if k.startswith("workspace") else float(v))
                                      for k, v in lim.items()}
            limits = LimitSettings(**values)
        except (TypeError, ValueError) as e:
            raise ValueError(f"limits: {e}") from e
        kw = {k: d[k] for k in ("camera_url", "robot_url", "gripper_url", "estimator", "last_project",
                                "live_period_s") if k in d}
        s = cls(limits=limits, **kw)
        try:
            s.validate()
        except TypeError as e:
            raise ValueError(str(e)) from e
        return s


def default_settings_path() -> Path:
    env = os.environ.get("SINREF_APP_SETTINGS")
    return Path(env) if env else Path.home() / ".config" / "sinref" / "app.json"


def load_settings(path: str | os.PathLike | None = None) -> tuple[AppSettings, str | None]:
    """``(settings, message)``: the stored settings, or the defaults and why (see module docstring)."""
    path = Path(path) if path is not None else default_settings_path()
    if not path.exists():
        return AppSettings(), None
    try:
        s = AppSettings.from_json(json.loads(path.read_text(encoding="utf-8")))
        return s, None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        kept = path.with_name(f"{path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}")
        n = 1
        while kept.exists():
            kept = path.with_name(f"{path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}.{n}")
            n += 1
        try:
            os.replace(path, kept)
            where = f"it was kept as {kept}"
        except OSError as e2:
            where = f"it could not be moved aside ({e2})"
        return AppSettings(), f"settings file {path} is unusable ({e}); using the defaults, {where}"


def save_settings(settings: AppSettings, path: str | os.PathLike | None = None) -> Path:
    """Validate and write ``settings`` atomically; raises :class:`CorruptFileError` if invalid."""
    try:
        settings.validate()
    except ValueError as e:
        raise CorruptFileError(f"refusing to save invalid settings: {e}") from e
    return atomic_write_json(Path(path) if path is not None else default_settings_path(), settings.to_json())


__all__ = ["AppSettings", "LimitSettings", "load_settings", "save_settings", "default_settings_path"]
