"""Puts this folder on sys.path (``import fleet``, ``import ardupilot_sitl``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
