"""Makes the shared helpers of this folder importable (``import fuzzing``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
