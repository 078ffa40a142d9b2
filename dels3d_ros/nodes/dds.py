"""The DDS settings of dels3d's processes, in one place."""

from __future__ import annotations

import os
from pathlib import Path

FASTDDS_PROFILE = Path(__file__).with_name("fastdds.xml")


def use_project_profile() -> None:
    """Point Fast DDS at the project's profile (large shared-memory segments) unless the user chose one."""
    os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
