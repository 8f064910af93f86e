"""Makes the repository importable as the package ``sportreg`` (for scripts and tests only).

The add-on itself uses relative imports; outside Blender's extension loader the
repository root still has to be given a package name.
"""

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


def load_sportreg():
    if "sportreg" in sys.modules:
        return sys.modules["sportreg"]
    spec = importlib.util.spec_from_file_location("sportreg", REPO / "__init__.py",
                                                  submodule_search_locations=[str(REPO)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["sportreg"] = module
    spec.loader.exec_module(module)
    return module
