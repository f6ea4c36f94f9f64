"""Make the test helpers (closed_loop, fake_sim, stack_procs) importable as plain modules."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
