"""The base of every configuration model: a leaf module, so that ``fgquad.config`` and the
subsystems' own config modules (``fgquad.lidar.config``) share one without an import cycle."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ConfigModel(BaseModel):
    """``extra="forbid"`` (a misspelt key is an error, also in nested models) and validated assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)
