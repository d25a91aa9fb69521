import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.dirname(__file__))

import hifoojax  # noqa: E402,F401  (x64 before any test builds arrays)
