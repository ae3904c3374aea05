"""teamgail: apprenticeship learning for heterogeneous multi-agent teams with learned communication."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("teamgail")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
