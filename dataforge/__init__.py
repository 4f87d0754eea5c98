"""dataforge: offline dataset building for vision-language navigation."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dataforge")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"
