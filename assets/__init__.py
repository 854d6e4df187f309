"""Data files shipped with surftrack (URDF, CAD profiles), importable so they are found from a wheel."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def asset_path(*parts: str) -> Path:
    """Absolute path of a shipped asset, e.g. ``asset_path("urdf", "tx90_polish.urdf")``.

    Raises:
        FileNotFoundError: naming the missing asset and where it was looked for.
    """
    path = Path(str(files("assets").joinpath(*parts)))
    if not path.exists():
        raise FileNotFoundError(
            f"surftrack asset {'/'.join(parts)!r} not found at {path}; "
            "reinstall the package (pip install -e .) so its assets are present"
        )
    return path
