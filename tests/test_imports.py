import subprocess
import sys

import pytest

NUMPY_ONLY = ["m2da", "m2da.config", "m2da.preprocess", "m2da.objects", "m2da.tracking", "m2da.geometry",
              "m2da.controller", "m2da.saliency"]


@pytest.mark.parametrize("module", NUMPY_ONLY)
def test_numpy_only_modules_do_not_import_torch(module):
    code = f"import sys, {module}; sys.exit(1 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0, f"{module} imports torch"
