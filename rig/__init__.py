"""softbend rig host: firmware link, devices, plans, runner, run folders, virtual rig, CLI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("softbend")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
