"""Settings of the controller server (pydantic-settings, ``ISPACE_SERVER_*``), built in a
factory, never at import time."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from server.pose_gate import GateMode
from shared.drive import MAX_WHEEL_ACCEL, MAX_WHEEL_SPEED, MOTOR_LAG_S, TRACK_M, DriveParams
from shared.limits import MAX_WORKSPACE_PIXELS


class ServerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ISPACE_SERVER_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    token: str = Field("", validation_alias=AliasChoices("ISPACE_TOKEN", "ISPACE_SERVER_TOKEN"))
    db_path: Path = Path("ispace-runs.sqlite3")
    workspace_width_m: float = Field(4.0, gt=0)
    workspace_height_m: float = Field(3.0, gt=0)
    max_upload_bytes: int = Field(8 * 1024 * 1024, gt=0)
    # The field is factorized on the pixel grid, so the grid is capped (the default is
    # shared with the scenario files and calibrations, which ask for no larger frame).
    max_workspace_pixels: int = Field(MAX_WORKSPACE_PIXELS, gt=0)
    # Every UGV followed costs a localization and a control step per frame.
    max_ugvs: int = Field(16, gt=0)
    flush_interval_s: float = Field(0.25, gt=0, le=1.0)
    gsm: bool = True  # scale commands by the Gain Scheduler Middleware
    predict: bool = True  # and predict the pose across the measured delay
    # Obstacles from every frame (people, doors), replanned at frame rate; off: the map
    # of the upload or the first frame only, the paper's frozen world.
    live_world: bool = True
    # How long a UGV with no way to its goal stands and waits for one to open before
    # the goal is given up as unreachable (the state is "blocked" meanwhile).
    blocked_wait_s: float = Field(30.0, gt=0, le=3600)
    # Which detections of a UGV are believed (server.pose_gate): "commands", those
    # within what the commands it was sent could drive; "top_speed", within its drive's
    # top speed (a camera filming a UGV this server does not steer); "off", all.
    pose_gate: GateMode = GateMode.COMMANDS
    telemetry_status_hz: float = Field(10.0, gt=0, le=60)
    telemetry_frame_hz: float = Field(5.0, gt=0, le=30)
    # The Foxglove WebSocket protocol (foxglove.websocket.v1) on this port, on the same
    # host as the server (docs/foxglove.md); None: off, and the SDK is not loaded.
    foxglove_port: int | None = Field(None, ge=0, le=65535)
    # The Foxglove port takes the token (?token=) and refuses a browser whose Origin is
    # not the server's own or one of these (comma-separated in the environment), such
    # as https://app.foxglove.dev; and it is refused on a host other than loopback
    # unless foxglove_public (it shows the camera and the true poses).
    foxglove_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    foxglove_public: bool = False
    # Keep the camera's frames, at most this often, while a run goes on, for the run's
    # recording (GET /api/runs/ID?format=mcap); 0: off (a frame is ~20 kB).
    record_frames_hz: float = Field(0.0, ge=0, le=30)
    # /metrics is open by default, for scrapers; true makes it need the bearer token, as
    # /api does.
    metrics_token: bool = False
    # A WebSocket peer (UGV, camera, dashboard) whose socket takes no message for this
    # long is closed and forgotten: its messages are only offered to it, never awaited
    # by the frame loop, so this bounds what a stalled peer holds, not the loop's time.
    peer_send_timeout_s: float = Field(2.0, gt=0, le=60)
    # A UGV acknowledges every command; one that acknowledges none for this long is
    # dropped. Twice the largest command-link round trip the system is designed for
    # (a 2.5 s loop delay all on the command link, each way: 5 s).
    ugv_ack_timeout_s: float = Field(10.0, gt=0, le=600)
    # The UGVs' drive, as the controller saturates to it and the GSM predicts it: the
    # reference UGV's unless a real one differs (shared.drive).
    ugv_track_m: float = Field(TRACK_M, gt=0)
    ugv_max_wheel_speed: float = Field(MAX_WHEEL_SPEED, gt=0)
    ugv_max_wheel_accel: float = Field(MAX_WHEEL_ACCEL, gt=0)
    ugv_motor_lag_s: float = Field(MOTOR_LAG_S, ge=0)
    # Goals per UGV (a token bucket, server.rate_limit): this many at once, then this
    # many a second; each costs a plan and a stored run.
    goal_burst: int = Field(10, ge=1, le=10_000)
    goal_rate_hz: float = Field(1.0, gt=0, le=1000)
    # The retention rule of the run store (server.store): an ended run is deleted once
    # keep_runs newer runs are stored, or keep_days after it ended; 0: no such limit.
    keep_runs: int = Field(1000, ge=0)
    keep_days: float = Field(0.0, ge=0, le=365_000)

    @field_validator("foxglove_origins", mode="before")
    @classmethod
    def _origins(cls, value: Any) -> list[str]:
        """A browser's ``Origin``: ``scheme://host[:port]``, no path; comma-separated in
        the environment."""
        items = value.split(",") if isinstance(value, str) else list(value)
        origins = []
        for item in items:
            origin = str(item).strip().rstrip("/").lower()
            if not origin:
                continue
            scheme, sep, rest = origin.partition("://")
            if scheme not in ("http", "https") or not sep or not rest or "/" in rest:
                raise ValueError(
                    f"{origin!r} is not an origin such as https://app.foxglove.dev "
                    "(a scheme and a host, no path)"
                )
            origins.append(origin)
        return origins

    def drive(self) -> DriveParams:
        return DriveParams(
            track_m=self.ugv_track_m,
            max_wheel_speed=self.ugv_max_wheel_speed,
            max_wheel_accel=self.ugv_max_wheel_accel,
            motor_lag_s=self.ugv_motor_lag_s,
        )


def load_settings(**overrides: object) -> ServerSettings:
    """Settings from the environment, with explicit overrides (e.g. from the CLI)."""
    return ServerSettings(**overrides)  # type: ignore[arg-type]
