"""The backend room's own exception family, rooted in the project-wide ``JimiError``."""

from __future__ import annotations

from drivers.errors import JimiError


class BackendError(JimiError):
    """Something the backend's own machinery (not one model or flow) could not do."""
