"""The rlbench server: hosts a problem and speaks protocol v1 (protocol/SPEC.md)."""

import importlib.metadata

__version__ = importlib.metadata.version("rlbench-server")
