"""Settings of the simulated UGV (pydantic-settings, ``ISPACE_UGV_*``).

Apart from the process (``ugv_client.process``, with its websockets) so that
``ispace ugv --help`` can list them, with their defaults, from this class.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from shared.ids import UGV_ID_RULE, check_ugv_id
from shared.startup import websocket_base
from ugv_client.intake import MAX_COMMAND_AGE_S


class UGVSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ISPACE_UGV_", extra="ignore")

    server: str = Field(
        "ws://127.0.0.1:8000", description="the server, ws://HOST:PORT or http://HOST:PORT"
    )
    id: Annotated[str, AfterValidator(check_ugv_id)] = Field(
        "ugv1", description=f"this UGV's id on the server: {UGV_ID_RULE}"
    )
    token: str = Field(
        "",
        validation_alias=AliasChoices("ISPACE_TOKEN", "ISPACE_UGV_TOKEN"),
        description="the bearer token the server checks (empty: the server refuses it)",
    )
    truth_host: str = Field(
        "127.0.0.1", description="where the true-pose WebSocket listens (for the camera)"
    )
    truth_port: int = Field(
        8001, ge=0, le=65535, description="the true-pose WebSocket's port (0: any free one)"
    )
    start_x: float = Field(0.30, description="start position, m")
    start_y: float = Field(0.30, description="start position, m")
    start_theta_deg: float = Field(0.0, description="start heading, degrees")
    seed: int = Field(0, description="seed of the wheel-speed noise")
    marker: int | None = Field(
        None,
        ge=0,
        le=15,
        description="the ArUco marker (DICT_4X4_50) on its top, for a fleet under one "
        "camera; none: the single UGV's disc marking",
    )
    # How this UGV differs from the drive the server models (ugv_client.kinematics).
    lag_scale: float = Field(1.0, gt=0, le=3.0, description="true motor lag / nominal")
    speed_scale: float = Field(1.0, gt=0, le=2.0, description="true wheel speed / commanded")
    slip_noise: float = Field(
        0.0, ge=0, le=0.5, description="std of each wheel's slowly varying relative slip"
    )
    cmd_timeout_s: float = Field(
        0.5, gt=0, description="the watchdog: stop when no valid command came for this long, s"
    )
    max_age_s: float = Field(
        MAX_COMMAND_AGE_S,
        gt=0,
        le=60,
        description="refuse commands that may be older than this, in s on the server's clock",
    )

    @field_validator("server")
    @classmethod
    def _websocket_base(cls, value: str) -> str:
        return websocket_base(value, "--server")
