"""tabletscreen's service layer: cards, data sets, mixing, campaigns and the CLI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tabletscreen")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
